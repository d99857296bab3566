"""The orchestrator's settings: one pydantic-settings object read from D2C_* environment variables.

Everything that decides how a run is carried out — the database, the data folder, the trainer, the
reward checks — and what the HTTP service needs besides. `d2c run`, `d2c serve`, `d2c experiment` and
the report loader all build their parts from it (services/orchestrator/wiring.py). The LLM provider
settings are the gateway's own (`GatewaySettings`, docs/configuration.md). `api_token` is a
SecretStr: never logged, never returned (its repr is '**********').
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

LOOPBACK_HOSTS = ("127.0.0.1", "::1", "localhost")


TrainerKind = Literal["batched", "local", "ray"]


class OrchestratorSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="D2C_", extra="ignore", case_sensitive=False)

    api_token: SecretStr | None = Field(
        default=None, description="bearer token; when set every endpoint requires it, when unset mutating "
                                  "endpoints are accepted from loopback clients only")
    database_url: str | None = Field(default=None, description="sqlite:///PATH or postgresql+psycopg://...; "
                                                               "default: DATA_DIR/d2c.sqlite")
    data_dir: Path = Field(default=Path("d2c-data"), description="artifacts, LLM cache, design pictures, "
                                                                 "default SQLite file")
    host: str = Field(default="127.0.0.1", description="address to bind")
    port: int = Field(default=8000, ge=0, le=65535)
    trainer: TrainerKind = Field(
        default="batched", description="batched: a round's same-task candidates train in one compiled program "
                                       "(the default everywhere); local: one brax training per candidate (the "
                                       "reference path); ray: batches on Ray trainer actors (implied by workers > 0)")
    batch_width: int | None = Field(default=None, ge=1, le=256,
                                    description="candidates per compiled program; fixed, every round of a task "
                                                "reuses one executable (default: the round's size)")
    training_time_limit_s: float = Field(default=21_600.0, gt=0, description="wall-clock limit per candidate, "
                                         "compilation included (a batch trains under its candidates' limit); past "
                                         "it the trainer process is ended and the candidate fails (time limit)")
    workers: int = Field(default=0, ge=0, le=256, description="0: train in this process's trainer (one child "
                                                             "process); N: a Ray pool of N trainer actors")
    worker_gpus: bool = Field(default=False, description="Ray actors take one GPU each instead of a CPU")
    ray_address: str | None = Field(default=None, description="Ray cluster of the workers: HOST:PORT, 'auto' or "
                                                              "'local'; default: RAY_ADDRESS if set, else 'local'")
    max_active_runs: int = Field(default=2, ge=1, le=64, description="runs advanced at the same time")
    executor_paused: bool = Field(default=False, description="accept runs but start none (maintenance)")
    reward_dry_run: bool = Field(default=True, description="reward checks include the sandboxed dry run")
    trainer_factory: str | None = Field(default=None, description="'module:callable' returning a TrainerPort, "
                                                                  "instead of the built-in trainers (tests, "
                                                                  "custom clusters)")
    lease_s: float = Field(default=30.0, gt=0, description="a run whose executor's heartbeat is older is "
                                                           "taken over by another executor")
    poll_interval_s: float = Field(default=1.0, gt=0, le=60)
    shutdown_grace_s: float = Field(default=10.0, ge=0, description="how long a shutdown waits for runs to "
                                                                    "reach a step boundary")
    max_body_bytes: int = Field(default=1_048_576, ge=1_024, le=1_073_741_824,
                                description="largest request body accepted (bytes); larger ones get 413")
    render_videos: bool = Field(default=True, description="render each trained candidate's evaluation rollout to "
                                                          "rollout.mp4 + rollout.webp after training (a failure "
                                                          "is recorded in video.json, never fails the candidate)")

    @field_validator("trainer_factory")
    @classmethod
    def _factory_path(cls, value: str | None) -> str | None:
        if value is not None and (value.count(":") != 1 or not all(value.split(":"))):
            raise ValueError(f"trainer_factory={value!r} must look like 'package.module:callable'")
        return value

    @property
    def trainer_kind(self) -> TrainerKind:
        """The trainer in use: `ray` whenever Ray workers are asked for, else `trainer`."""
        return "ray" if self.workers > 0 else self.trainer

    @property
    def artifact_root(self) -> Path:
        return (self.data_dir / "artifacts").resolve()

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'd2c.sqlite').resolve()}"

    @property
    def token(self) -> str | None:
        value = self.api_token.get_secret_value() if self.api_token is not None else ""
        return value or None
