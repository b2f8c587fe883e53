"""The sequencer's settings: one pydantic-settings object, read once from the environment.

Every field can be set as `REBARTIE_<FIELD>` (for example `REBARTIE_PORT=8080`); the bus's
fields nest with a double underscore (`REBARTIE_BUS__CONNECT='["tcp/10.0.0.2:7447"]'`).
Command-line options override the environment.

Security: `api_keys` (or `api_keys_file`, one key a line, for container secrets) turns on
bearer-token checks for the job endpoints; with neither the API is open, as suits the
local default on loopback. Admission: `intake_slots` uploads are read and checked at once
(bounded memory), `queue_size` jobs wait at most; past either a request gets 429 with
`Retry-After: retry_after_s`.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, NonNegativeFloat, PositiveFloat, PositiveInt, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from rebartie.shared.bus import BusSettings

REQUIRED_SERVICES = ("perception", "pose_sampler")
MIN_API_KEY_CHARS = 16


class SequencerSettings(BaseSettings):
    """How the sequencer serves HTTP, stores jobs, runs them and talks to the services."""

    model_config = SettingsConfigDict(
        env_prefix="REBARTIE_", env_nested_delimiter="__", extra="ignore", frozen=True
    )

    bus: BusSettings = Field(default_factory=BusSettings)
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    data_dir: Path = Field(Path("."), description="jobs.sqlite3, scans/ and recordings/")
    database_url: SecretStr | None = Field(
        None, description="postgresql://... : the job store in PostgreSQL (default SQLite)"
    )
    max_upload_bytes: PositiveInt = 256 * 2**20
    max_points: PositiveInt = 5_000_000
    queue_size: PositiveInt = Field(64, description="queued jobs beyond this are refused (429)")
    intake_slots: PositiveInt = Field(4, description="uploads read and checked at once")
    intake_wait_s: PositiveFloat = Field(10.0, description="wait for an intake slot, then 429")
    retry_after_s: PositiveInt = Field(10, description="Retry-After of a 429")
    api_keys: tuple[SecretStr, ...] = Field(
        (), description="bearer tokens the job endpoints accept; none (and no file): open"
    )
    api_keys_file: Path | None = Field(None, description="more API keys, one a line")
    concurrency: PositiveInt = Field(1, description="jobs run at once (worker threads)")
    max_attempts: PositiveInt = Field(2, description="runs of a job cut off by a restart")
    predetect_timeout_s: PositiveFloat = 30.0
    perception_timeout_s: PositiveFloat = 60.0
    sampling_timeout_s: PositiveFloat = 600.0  # a batch of 36 crops on a busy 2-core CPU
    shutdown_timeout_s: PositiveFloat = 10.0
    service_wait_s: NonNegativeFloat = Field(
        30.0, description="a job waits this long for a missing service before failing"
    )
    services: tuple[str, ...] = REQUIRED_SERVICES
    rerun_connect: str | None = Field(
        None, description="stream each job live to this viewer too, e.g. rerun+http://..."
    )
    record: bool = Field(True, description="write recordings/<id>.rrd for every job")
    max_recorded_points: PositiveInt = Field(300_000, description="scan points drawn per layer")
    sse_poll_s: PositiveFloat = Field(0.2, description="how often an SSE stream looks for events")

    @field_validator("api_keys")
    @classmethod
    def _long_keys(cls, keys: tuple[SecretStr, ...]) -> tuple[SecretStr, ...]:
        for number, key in enumerate(keys):
            check_api_key(key.get_secret_value(), f"api_keys[{number}]")
        return keys

    @property
    def database_path(self) -> Path:
        """The SQLite job store."""
        return self.data_dir / "jobs.sqlite3"

    @property
    def scans_dir(self) -> Path:
        """Uploaded scans, one file `<id>.<ext>` per job."""
        return self.data_dir / "scans"

    @property
    def recordings_dir(self) -> Path:
        """Rerun recordings, one file `<id>.rrd` per job."""
        return self.data_dir / "recordings"

    def recording_path(self, job_id: str) -> Path:
        """The `.rrd` file of a job."""
        return self.recordings_dir / f"{job_id}.rrd"


def check_api_key(key: str, where: str) -> None:
    """ValueError naming `where` unless `key` is long enough and holds no white space."""
    if len(key) < MIN_API_KEY_CHARS:
        raise ValueError(f"{where}: an API key needs at least {MIN_API_KEY_CHARS} characters")
    if any(char.isspace() for char in key):
        raise ValueError(f"{where}: an API key must not contain white space")
