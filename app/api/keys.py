"""Gateway keys (admin): create (shown once), list, revoke."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from app.api.deps import AdminDep, SessionDep
from app.api.problems import ProblemError, problem_responses
from app.api.schemas import KeyCreate, KeyCreated, KeyOut
from app.db import crossings as crossings_repo
from app.db import gateway_keys as keys_repo
from app.db import users as users_repo
from app.db.models import GatewayKey

router = APIRouter(prefix="/keys", tags=["gateway keys"])


def key_out(key: GatewayKey) -> KeyOut:
    return KeyOut(
        id=key.id,
        name=key.name,
        prefix=key.prefix,
        crossings=sorted(c.code for c in key.crossings),
        created_at=key.created_at,
        last_used_at=key.last_used_at,
        revoked_at=key.revoked_at,
    )


@router.post(
    "",
    status_code=201,
    response_model=KeyCreated,
    summary="Create a gateway key scoped to crossings (admin); the key is shown only here",
    responses=problem_responses(400, 401, 403, 404, 422),
)
def create_key(body: KeyCreate, session: SessionDep, admin: AdminDep) -> KeyCreated:
    crossings = []
    for code in dict.fromkeys(body.crossings):
        crossing = crossings_repo.get_by_code(session, code)
        if crossing is None:
            raise ProblemError(404, "unknown_crossing", f"no crossing with code {code!r}")
        crossings.append(crossing)
    key, plaintext = keys_repo.create_key(session, body.name, crossings)
    users_repo.audit(
        session,
        admin.actor,
        "key.create",
        target=f"key:{key.id}",
        details={
            "name": key.name,
            "prefix": key.prefix,
            "crossings": sorted(c.code for c in crossings),
        },
    )  # never the key
    session.commit()
    return KeyCreated(**key_out(key).model_dump(), key=plaintext)


@router.get(
    "",
    response_model=list[KeyOut],
    summary="Every gateway key (no secrets) (admin)",
    responses=problem_responses(401, 403),
)
def list_keys(session: SessionDep, _admin: AdminDep) -> list[KeyOut]:
    return [key_out(k) for k in keys_repo.list_keys(session)]


@router.post(
    "/{key_id}:revoke",
    response_model=KeyOut,
    summary="Revoke a gateway key (admin); it stops working at once",
    responses=problem_responses(401, 403, 404, 422),
)
def revoke_key(
    key_id: Annotated[int, Path(ge=1, le=2**63 - 1)], session: SessionDep, admin: AdminDep
) -> KeyOut:
    key = keys_repo.get_key(session, key_id)
    if key is None:
        raise ProblemError(404, "unknown_key", f"no gateway key with id {key_id}")
    keys_repo.revoke(session, key)
    users_repo.audit(
        session,
        admin.actor,
        "key.revoke",
        target=f"key:{key.id}",
        details={"name": key.name, "prefix": key.prefix},
    )
    session.commit()
    return key_out(key)
