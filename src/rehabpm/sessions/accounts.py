"""Accounts (argon2-hashed passwords, two roles) and the first start of a database.

Roles (docs/sessions.md, "Who may do what"): a **therapist** adds patients,
calibrates and accepts their ranges, adds programs and runs sessions; an
**engineer** does all that and also changes the deployment's settings
(``rehabpm.sessions.settings``) and creates accounts.
"""

from __future__ import annotations

import re
import secrets

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import func, select

from rehabpm.sessions.audit import record
from rehabpm.sessions.db import Database, SessionsError
from rehabpm.sessions.models import Account
from rehabpm.sessions.programs import import_bundled_programs

__all__ = [
    "ENGINEER",
    "INITIAL_ENGINEER",
    "MIN_PASSWORD_LENGTH",
    "ROLES",
    "THERAPIST",
    "USERNAME_PATTERN",
    "authenticate",
    "create_account",
    "get_account",
    "has_role",
    "hash_password",
    "initialise",
    "list_accounts",
    "require_role",
    "set_password",
    "verify_password",
]

THERAPIST = "therapist"
ENGINEER = "engineer"
ROLES = (THERAPIST, ENGINEER)
USERNAME_PATTERN = r"^[a-z][a-z0-9_.-]{2,31}$"
MIN_PASSWORD_LENGTH = 8
INITIAL_ENGINEER = "engineer"
"""The account :func:`initialise` creates on an empty database."""

_HASHER = PasswordHasher()  # argon2id with the library's default (RFC 9106 low-memory) costs


def hash_password(password: str) -> str:
    """The argon2id hash of ``password`` (a PHC string with its salt and costs)."""
    return _HASHER.hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    """Whether ``password`` matches ``password_hash``; a malformed hash is a mismatch."""
    try:
        return _HASHER.verify(password_hash, password)
    except (VerificationError, InvalidHashError):
        return False


def _check_password(password: str) -> None:
    if len(password) < MIN_PASSWORD_LENGTH:
        raise SessionsError(f"password: at least {MIN_PASSWORD_LENGTH} characters")


def _check_username(username: str) -> None:
    if not isinstance(username, str) or not re.fullmatch(USERNAME_PATTERN, username):
        raise SessionsError(
            f"username: {username!r} does not match {USERNAME_PATTERN} (lower case, 3-32)"
        )


def create_account(
    db: Database, username: str, role: str, password: str | None = None, *, by: str
) -> tuple[Account, str]:
    """Create an account; returns it and its password.

    ``password=None`` makes a one-time password (``secrets.token_urlsafe(12)``) that must
    be changed at the first login (``must_change_password``).

    Raises:
        SessionsError: a username not matching :data:`USERNAME_PATTERN`, a taken one, a
            role not in :data:`ROLES`, a password shorter than 8 characters.
    """
    _check_username(username)
    if role not in ROLES:
        raise SessionsError(f"role: {role!r} is not one of {', '.join(ROLES)}")
    one_time = password is None
    if password is None:
        password = secrets.token_urlsafe(12)
    _check_password(password)
    with db.session() as session:
        if session.scalar(select(Account).where(Account.username == username)) is not None:
            raise SessionsError(f"username: {username!r} is taken")
        account = Account(
            username=username, password_hash=hash_password(password), role=role,
            must_change_password=one_time, active=True,
        )  # fmt: skip
        session.add(account)
        record(session, by, "account.create", username, {"role": role})
    return account, password


def get_account(db: Database, username: str) -> Account | None:
    """The account ``username``, or ``None``."""
    with db.session() as session:
        return session.scalar(select(Account).where(Account.username == username))


def list_accounts(db: Database) -> list[Account]:
    """Every account, by username."""
    with db.session() as session:
        return list(session.scalars(select(Account).order_by(Account.username)))


def authenticate(db: Database, username: str, password: str) -> Account | None:
    """The active account whose password is ``password``, else ``None``.

    A hash made with older argon2 costs is replaced by one with the present costs.
    """
    with db.session() as session:
        account = session.scalar(select(Account).where(Account.username == username))
        if account is None:
            hash_password(password)  # the same time as a wrong password: no username probe
            return None
        if not account.active or not verify_password(account.password_hash, password):
            return None
        if _HASHER.check_needs_rehash(account.password_hash):
            account.password_hash = hash_password(password)
        return account


def set_password(db: Database, username: str, password: str) -> None:
    """Set ``username``'s password (and clear ``must_change_password``).

    Raises:
        SessionsError: no such account, or a password shorter than 8 characters.
    """
    _check_password(password)
    with db.session() as session:
        account = session.scalar(select(Account).where(Account.username == username))
        if account is None:
            raise SessionsError(f"username: no account {username!r}")
        account.password_hash = hash_password(password)
        account.must_change_password = False
        record(session, username, "account.password", username)


def has_role(held: str, needed: str) -> bool:
    """Whether an account with the role ``held`` may do what needs ``needed`` (an engineer
    has every role)."""
    return held == needed or held == ENGINEER


def require_role(db: Database, username: str, role: str) -> Account:
    """The active account ``username`` if it has ``role`` (an engineer has every role).

    Raises:
        SessionsError: no such active account, or it lacks the role.
    """
    account = get_account(db, username)
    if account is None or not account.active:
        raise SessionsError(f"{username!r}: no active account")
    if not has_role(account.role, role):
        raise SessionsError(f"{username!r} is a {account.role}; this needs a {role}")
    return account


def initialise(db: Database) -> tuple[str, str] | None:
    """On a database without accounts: create the engineer account ``engineer`` with a
    one-time password and import the bundled programs (``programs/*.toml``).

    Returns ``(username, password)``, or ``None`` (and does nothing) when accounts exist.
    """
    with db.session() as session:
        if session.scalar(select(func.count()).select_from(Account)):
            return None
    _, password = create_account(db, INITIAL_ENGINEER, ENGINEER, by="rehabpm")
    import_bundled_programs(db, by="rehabpm")
    return INITIAL_ENGINEER, password
