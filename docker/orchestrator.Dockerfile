# syntax=docker/dockerfile:1.7
# debate2create/orchestrator:0.1.0 — the CPU image: the REST API and dashboard (`d2c serve`), the
# debate engine, the reward sandbox (JAX on CPU), and the Ray head node of the compose and KubeRay
# clusters (it holds the same Ray as the workers, which Ray requires of every node and driver).
#
#   docker build -f docker/orchestrator.Dockerfile -t debate2create/orchestrator:0.1.0 .
#
# Every Python package comes from the repository's requirements.lock, installed with --require-hashes,
# so this image and debate2create/worker run the very same Ray, JAX, Brax and MuJoCo. Built for
# linux/amd64 (the lock's wheels were resolved there).
ARG PYTHON_IMAGE=python:3.11-slim-bookworm
FROM ${PYTHON_IMAGE}

LABEL org.opencontainers.image.title="debate2create/orchestrator" \
      org.opencontainers.image.version="0.1.0" \
      org.opencontainers.image.description="Debate2Create orchestrator: REST API, dashboard, debate engine, Ray head" \
      org.opencontainers.image.licenses="Apache-2.0"

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    JAX_PLATFORMS=cpu \
    RAY_USAGE_STATS_ENABLED=0 \
    D2C_DATA_DIR=/data \
    D2C_JAX_CACHE_DIR=/data/jax-cache

# Mesa EGL/OSMesa: headless MuJoCo rendering of design pictures on a CPU.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libegl1 libgl1-mesa-dri libosmesa6 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/d2c
# Into the image's own Python (not a venv): Ray's cluster launcher and KubeRay run commands in login
# shells, whose PATH still holds /usr/local/bin.
COPY requirements.lock docker/requirements-build.lock ./
RUN pip install --require-hashes --no-deps -r requirements.lock \
 && pip install --require-hashes --no-deps -r requirements-build.lock

COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
COPY cli ./cli
RUN pip install --no-deps --no-build-isolation --no-index . \
 && d2c --help >/dev/null \
 && python -c "import ray, jax, services.orchestrator.api.app, services.trainer_worker.pool"

COPY --chmod=0755 docker/entrypoint.sh /usr/local/bin/d2c-entrypoint
COPY --chmod=0755 docker/wait_for_ray.py /usr/local/bin/d2c-wait-for-ray

RUN useradd --create-home --uid 1000 --shell /bin/bash d2c \
 && mkdir -p /data/jax-cache \
 && chown -R d2c:d2c /data
USER d2c
WORKDIR /home/d2c

# 8000: REST API and dashboard; 6379: Ray GCS (as head); 10001: Ray Client (as head).
EXPOSE 8000 6379 10001
ENTRYPOINT ["/usr/local/bin/d2c-entrypoint"]
CMD ["d2c", "serve", "--host", "0.0.0.0", "--port", "8000"]
