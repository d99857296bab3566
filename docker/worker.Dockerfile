# syntax=docker/dockerfile:1.7
# debate2create/worker:0.1.0 — the GPU image: trainer nodes of a Ray cluster (`d2c worker`), with
# JAX on CUDA, MuJoCo/MJX and Brax. It also holds the orchestrator (same lock, same project), so a
# single GPU box can run everything from this one image.
#
#   docker build -f docker/worker.Dockerfile -t debate2create/worker:0.1.0 .
#
# Every Python package comes from the repository's requirements.lock (the same file as the
# orchestrator image), installed with --require-hashes, plus the CUDA plugin of jaxlib below. The
# host needs only the NVIDIA driver (>= 525 for CUDA 12) and the NVIDIA container toolkit: the CUDA
# libraries come as NVIDIA's wheels. Built for linux/amd64.
ARG PYTHON_IMAGE=python:3.11-slim-bookworm
FROM ${PYTHON_IMAGE}

# The CUDA plugin of jaxlib, pinned: jax-cuda12-plugin 0.10.2 must equal jaxlib 0.10.2 of
# requirements.lock exactly (jax refuses a plugin of another version and falls back to the CPU).
# docker/requirements-cuda.lock holds it, its PJRT runtime and the NVIDIA CUDA 12 wheels (cuBLAS,
# cuDNN, cuFFT, cuSOLVER, cuSPARSE, NCCL, nvJitLink, ...), all with hashes; when jaxlib moves in
# requirements.lock, move this pin and regenerate that file (docs/deployment.md).
ARG JAX_CUDA_PLUGIN_VERSION=0.10.2

LABEL org.opencontainers.image.title="debate2create/worker" \
      org.opencontainers.image.version="0.1.0" \
      org.opencontainers.image.description="Debate2Create trainer worker: Ray node with JAX on CUDA, MuJoCo/MJX, Brax" \
      org.opencontainers.image.licenses="Apache-2.0"

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility \
    XLA_PYTHON_CLIENT_PREALLOCATE=false \
    RAY_USAGE_STATS_ENABLED=0 \
    D2C_DATA_DIR=/data \
    D2C_JAX_CACHE_DIR=/data/jax-cache

# Mesa EGL/OSMesa: MuJoCo imports its EGL context when MUJOCO_GL=egl, and renders headless with it.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libegl1 libgl1-mesa-dri libosmesa6 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/d2c
# Into the image's own Python (not a venv): Ray's cluster launcher and KubeRay run commands in login
# shells, whose PATH still holds /usr/local/bin.
COPY requirements.lock docker/requirements-build.lock docker/requirements-cuda.lock ./
RUN grep -q "^jaxlib==${JAX_CUDA_PLUGIN_VERSION} " requirements.lock \
 && grep -q "^jax-cuda12-plugin==${JAX_CUDA_PLUGIN_VERSION} " requirements-cuda.lock \
 && pip install --require-hashes --no-deps -r requirements.lock \
 && pip install --require-hashes --no-deps -r requirements-cuda.lock \
 && pip install --require-hashes --no-deps -r requirements-build.lock

COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
COPY cli ./cli
RUN pip install --no-deps --no-build-isolation --no-index . \
 && python -m cli.worker --help >/dev/null \
 && python -c "import ray, jax, mujoco, mujoco.mjx, brax, services.trainer_worker.training" \
 && python -c "from importlib.metadata import version as v; \
assert v('jax-cuda12-plugin') == v('jax-cuda12-pjrt') == v('jaxlib') == '${JAX_CUDA_PLUGIN_VERSION}', 'CUDA plugin and jaxlib differ'"

COPY --chmod=0755 docker/entrypoint.sh /usr/local/bin/d2c-entrypoint
COPY --chmod=0755 docker/wait_for_ray.py /usr/local/bin/d2c-wait-for-ray

RUN useradd --create-home --uid 1000 --shell /bin/bash d2c \
 && mkdir -p /data/jax-cache \
 && chown -R d2c:d2c /data
USER d2c
WORKDIR /home/d2c

ENTRYPOINT ["/usr/local/bin/d2c-entrypoint"]
# Joins the cluster at RAY_ADDRESS with every GPU the container sees; `ray start --block` takes over.
CMD ["d2c", "worker"]
