"""Pydantic request and response models of the API (they make the OpenAPI spec exact)."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, field_validator

from app.api.problems import Problem

PassageStatus = Literal["queued", "processing", "done", "rejected", "failed"]
RailPad = Literal["soft", "stiff"]
Direction = Literal["facing", "trailing"]
CODE_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,31}$"


def _iso_datetime(value: Any) -> Any:
    # Lax pydantic reads "0.5" as a Unix time; the API documents ISO 8601 only.
    if isinstance(value, str):
        try:
            return dt.datetime.fromisoformat(value.strip().replace("Z", "+00:00"))
        except ValueError:
            raise ValueError("must be an ISO 8601 date-time, e.g. 2024-03-01T08:14:00Z") from None
    if isinstance(value, dt.datetime):
        return value
    raise ValueError("must be an ISO 8601 date-time string")


IsoDatetime = Annotated[dt.datetime, BeforeValidator(_iso_datetime)]


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


# --- crossings -------------------------------------------------------------------------------


class CrossingFields(BaseModel):
    # Strict: a number is not a name and 0 is not a date (the OpenAPI schema says so too).
    model_config = ConfigDict(extra="forbid", strict=True)

    site: str | None = Field(default=None, max_length=128)
    name: str | None = Field(default=None, max_length=200)
    design: str | None = Field(default=None, max_length=32, examples=["EV-60E"])
    rail_pad: RailPad | None = None
    direction: Direction | None = None
    radius_m: float | None = Field(default=None, gt=0, description="Turnout radius, m")
    sensor_id: str | None = Field(default=None, max_length=64)
    disp_limit_mm: float | None = Field(
        default=None, gt=0, le=100, description="Maintenance limit, mm (default 3)"
    )
    installed_on: dt.date | None = Field(default=None, description="ISO date, YYYY-MM-DD")

    @field_validator("installed_on", mode="before")
    @classmethod
    def _iso_date(cls, value: Any) -> Any:
        # JSON has no date type: accept exactly an ISO 8601 date string (strict mode alone
        # would refuse every string when FastAPI validates the decoded JSON).
        if value is None or isinstance(value, dt.date):
            return value
        if isinstance(value, str):
            try:
                return dt.date.fromisoformat(value)
            except ValueError:
                raise ValueError("must be an ISO 8601 date, YYYY-MM-DD") from None
        raise ValueError("must be an ISO 8601 date string, YYYY-MM-DD")


class CrossingCreate(CrossingFields):
    code: str = Field(pattern=CODE_PATTERN, examples=["HOR-22A"])


class CrossingPatch(CrossingFields):
    """Only the fields present are changed; ``null`` clears a field (not the limit)."""


class CrossingOut(_Out):
    id: int
    code: str
    site: str | None
    name: str | None
    design: str | None
    rail_pad: str | None
    direction: str | None
    radius_m: float | None
    sensor_id: str | None
    disp_limit_mm: float
    installed_on: dt.date | None
    created_at: dt.datetime


# --- uploads ---------------------------------------------------------------------------------


class UploadAccepted(BaseModel):
    passage_id: int
    status: PassageStatus = Field(description="'queued' for a new passage")
    status_url: str
    duplicate: bool = Field(default=False, description="True: this content was already stored")
    sha256: str


class BatchMemberResult(BaseModel):
    name: str = Field(description="Member name inside the archive")
    status_code: int = Field(description="What a single upload of this file would have got")
    passage_id: int | None = None
    status: PassageStatus | None = None
    status_url: str | None = None
    duplicate: bool = False
    problem: Problem | None = None


class BatchResult(BaseModel):
    accepted: int
    duplicates: int
    rejected: int
    results: list[BatchMemberResult]


# --- passages --------------------------------------------------------------------------------


class AxleOut(BaseModel):
    t_s: float = Field(description="Time of the axle's displacement maximum, s")
    disp_mm: float = Field(description="Sleeper displacement under the axle, mm, down +")


class BogieOut(BaseModel):
    t_s: float = Field(description="Time of the bogie centre, s")
    max_disp_mm: float


class ResultOut(_Out):
    algorithm_version: str
    created_at: dt.datetime
    status: Literal["ok", "rejected"]
    reject_reason: str | None
    fs_hz: float
    duration_s: float
    peak_acc_g: float
    speed_mps: float | None
    speed_source: str | None
    speed_uncertainty_mps: float | None
    train_type: str | None
    train_subtype: str | None
    similarity: float | None
    similarities: dict[str, float] | None
    reference_set_version: str | None
    cutoff_hz: float | None
    max_disp_mm: float | None
    mean_axle_max_disp_mm: float | None
    last_bogie_max_disp_mm: float | None
    band_rms_mm: float | None
    long_wave_energy_share: float | None
    quasi_static_max_disp_mm: float | None
    transient_end_s: float | None
    axle_count: int
    bogie_count: int
    flags: list[str]
    params: dict[str, Any]
    axles: list[AxleOut]
    bogies: list[BogieOut]
    last_bogie_signature_mm: list[float] | None = Field(
        default=None, description="On the grid -4..4 m step 0.05 m from the bogie centre"
    )


class Uploader(BaseModel):
    """Who uploaded a passage: a gateway key (by id and name, never the key) or a user."""

    kind: Literal["gateway_key", "user"]
    id: int = Field(description="Gateway key id (as in GET /api/v1/keys) or user id")
    name: str = Field(description="The key's name or the username")


class PassageOut(BaseModel):
    id: int
    crossing_code: str
    status: PassageStatus
    reject_reason: str | None
    recorded_at: dt.datetime
    received_at: dt.datetime
    sha256: str
    size_bytes: int
    format: str
    fs_hz: float | None
    duration_s: float | None
    metadata: dict[str, Any] | None
    algorithm_version: str | None
    pending_jobs: int = Field(description="Queued or running jobs (e.g. a reprocess)")
    last_error: str | None = Field(description="Error of the latest job, if it failed")
    links: dict[str, str]
    uploaded_by: Uploader | None = Field(
        description="The gateway key or user that uploaded it; null for the admin token and "
        "for passages stored before uploaders were recorded"
    )
    result: ResultOut | None


class PassageSummary(BaseModel):
    id: int
    recorded_at: dt.datetime
    received_at: dt.datetime
    status: PassageStatus
    reject_reason: str | None
    algorithm_version: str | None
    train_type: str | None
    speed_mps: float | None
    max_disp_mm: float | None
    mean_axle_max_disp_mm: float | None
    last_bogie_max_disp_mm: float | None
    status_url: str


class PassagePage(BaseModel):
    items: list[PassageSummary]
    next_cursor: str | None = Field(description="Pass as ?cursor= for the next page")


class DisplacementOut(BaseModel):
    passage_id: int
    algorithm_version: str
    fs_hz: float = Field(description="Sample rate of disp_mm after decimation by step, Hz")
    t0_s: float = Field(description="Time of the first sample from the recording start, s")
    step: int
    speed_mps: float | None
    disp_mm: list[float] = Field(description="Sleeper displacement, mm, positive down")


class ReprocessOut(BaseModel):
    crossing_code: str
    enqueued: int
    skipped: int = Field(description="Passages that already had a queued or running job")


# --- gateway keys ----------------------------------------------------------------------------


class KeyCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=128, description="Gateway name")
    crossings: list[str] = Field(min_length=1, max_length=1000, description="Crossing codes")


class KeyOut(_Out):
    id: int
    name: str
    prefix: str
    crossings: list[str]
    created_at: dt.datetime
    last_used_at: dt.datetime | None
    revoked_at: dt.datetime | None


class KeyCreated(KeyOut):
    key: str = Field(description="The key itself; shown only in this response")


# --- health ----------------------------------------------------------------------------------


class Health(BaseModel):
    status: Literal["ok"]


class Ready(BaseModel):
    status: Literal["ready", "not_ready"]
    database: bool
    migrations_at_head: bool
    detail: str | None = None
