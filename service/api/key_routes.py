"""The /v1/keys routes (admin): list keys, create one (its secret shown once), revoke one.

Each handler translates HTTP to one call of :mod:`service.auth`.
"""

from __future__ import annotations

from fastapi import APIRouter

from service import auth
from service.api.deps import AdminScope, SessionDep, State
from service.api.params import PathId
from service.schemas import KeyCreate, KeyCreated, KeyPublic

router = APIRouter(prefix="/v1", tags=["keys"], dependencies=[AdminScope])


@router.get("/keys")
def keys_list(session: SessionDep) -> list[KeyPublic]:
    """Every key, revoked and expired ones too: prefix, name, scopes, created, last used."""
    return auth.list_keys(session)


@router.post("/keys", status_code=201)
def keys_create(body: KeyCreate, session: SessionDep, state: State) -> KeyCreated:
    """A new key; the answer holds it (`key`), and nothing shows it again."""
    created = auth.create_key_public(session, body, state.settings.secret_key)
    session.commit()
    return created


@router.get("/keys/{key_id}")
def keys_get(key_id: PathId, session: SessionDep) -> KeyPublic:
    return auth.key_public(auth.get_key(session, key_id))


@router.post("/keys/{key_id}/revoke")
def keys_revoke(key_id: PathId, session: SessionDep) -> KeyPublic:
    """Revoke the key: the next request made with it gets 401, in every process."""
    revoked = auth.revoke_key(session, key_id)
    session.commit()
    return revoked
