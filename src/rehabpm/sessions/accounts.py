"""Accounts (argon2-hashed passwords, two roles), the password rules, the login throttle
and the first start of a database.

Roles (docs/sessions.md, "Who may do what"): a **therapist** adds patients,
calibrates and accepts their ranges, adds programs and runs sessions; an
**engineer** does all that and also changes the deployment's settings
(``rehabpm.sessions.settings``), creates accounts and unlocks them.

**Passwords** (:func:`check_password`): at least 12 characters, not a common one
(:data:`COMMON_PASSWORDS`, also with digits, symbols or look-alike digits around it,
or repeated), not the user name.

**The login throttle** (:func:`login_blocked`, :func:`record_login_failure`): the failed
logins are counted per account name (whether the account exists or not: no probe of
which do) and per client address, in the database (``login_throttle``). Past a number
of free failures each further one makes the next attempt wait, the wait doubling up to
15 min (:data:`ACCOUNT_SCHEDULE`, :data:`ADDRESS_SCHEDULE`; docs/console.md says why).
An attempt made before then is refused at once, without checking its password (no
sleep: nothing waits on the server). A success clears the account's count, an
engineer's :func:`unlock_account` too; an hour without a failure forgets either count.
"""

from __future__ import annotations

import itertools
import re
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import case, func, or_, select, update
from sqlalchemy.exc import IntegrityError

from rehabpm.sessions.audit import record
from rehabpm.sessions.db import Database, SessionsError
from rehabpm.sessions.models import Account, LoginThrottle, ThrottleKind, utc_now
from rehabpm.sessions.programs import import_bundled_programs

__all__ = [
    "ACCOUNT_SCHEDULE",
    "ADDRESS_SCHEDULE",
    "COMMON_PASSWORDS",
    "ENGINEER",
    "INITIAL_ENGINEER",
    "MAX_PASSWORD_LENGTH",
    "MIN_PASSWORD_LENGTH",
    "ROLES",
    "THERAPIST",
    "USERNAME_PATTERN",
    "LoginBlocked",
    "ThrottleSchedule",
    "ThrottleState",
    "authenticate",
    "check_password",
    "create_account",
    "get_account",
    "has_role",
    "hash_password",
    "initialise",
    "list_accounts",
    "login_blocked",
    "password_problem",
    "record_login_failure",
    "record_login_success",
    "require_role",
    "set_password",
    "throttle_states",
    "unlock_account",
    "verify_password",
]

THERAPIST = "therapist"
ENGINEER = "engineer"
ROLES = (THERAPIST, ENGINEER)
USERNAME_PATTERN = r"^[a-z][a-z0-9_.-]{2,31}$"
MIN_PASSWORD_LENGTH = 12
"""NIST SP 800-63B asks 8 at least and a check against known ones; 12 makes an online
guess (already throttled) hopeless for any password that is not on a list."""
MAX_PASSWORD_LENGTH = 256
"""A bound on what is hashed (argon2 takes any length; a form field needs a limit)."""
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


COMMON_PASSWORDS = frozenset(
    """
password passwort contrasena contrasenya motdepasse wachtwoord parola senha haslo
qwerty qwertz azerty qwertyuiop asdfghjkl zxcvbnm qazwsx qazwsxedc zaq zaqxsw qweasd
asdf qwer zxcv abc abcd abcdef abcdefgh abcdefghijkl alphabet
iloveyou iloveu loveme lovely love teamo tequiero
admin administrator root user guest test testing demo default changeme welcome
letmein access login logon secret mypassword yourpassword newpassword oldpassword
nopassword passpass onetime temporary temp master trustno
monkey dragon football baseball soccer hockey basketball futbol sunshine shadow
princess princesa superman batman spiderman starwars pokemon minecraft matrix
michael jessica charlie jordan hunter ranger buster killer george andrew thomas robert
daniel michelle bailey harley maggie tigger ginger pepper cookie cheese chocolate
hello freedom whatever ninja mustang flower summer winter spring autumn
computer internet google facebook apple iphone samsung windows microsoft linux ubuntu
liverpool chelsea arsenal barcelona realmadrid madrid valencia espana
rehabpm console therapist therapy engineer clinic hospital patient physio knee robot
correcthorsebatterystaple
""".split()
)
"""Common passwords and the words they are made of (lower case, letters only): a
password is common when its letters, with look-alike digits read as letters or not, are
one of these or one of these repeated (``Password2024!``, ``p@ssw0rd``, ``qwertyqwerty``).
A short list on purpose (the issue's "a small list of common ones"): the length rule
already refuses the short ones, and the throttle bounds online guessing."""

_LOOKALIKE = str.maketrans("013457@$!", "oieastasi")


def _letters(text: str) -> str:
    return "".join(c for c in text if c.isalpha())


def _is_common(password: str) -> bool:
    lowered = password.lower()
    # Digits and symbols around the letters dropped; inside them read as the letters they
    # look like ("p@ssw0rd").
    inner = re.sub(r"^[^a-z]+|[^a-z]+$", "", lowered)
    for letters in {_letters(lowered), _letters(inner.translate(_LOOKALIKE))}:
        if not letters:
            continue
        for word in COMMON_PASSWORDS:
            repeats, rest = divmod(len(letters), len(word))
            if rest == 0 and letters == word * repeats:
                return True
    return False


def _is_sequence(password: str) -> bool:
    """Mostly runs like ``123456789012``, ``abcdefghijkl`` or ``aaaa``: 3 in 4 neighbours
    the same character or the next or previous one (``9`` and ``0`` are neighbours)."""

    def near(a: str, b: str) -> bool:
        if a.isdigit() and b.isdigit():
            return (int(b) - int(a)) % 10 in (0, 1, 9)
        return abs(ord(b.lower()) - ord(a.lower())) <= 1

    pairs = list(itertools.pairwise(password))
    return sum(near(a, b) for a, b in pairs) >= 0.75 * len(pairs)


def password_problem(password: str, *, username: str | None = None) -> str | None:
    """What is wrong with ``password`` as a new password (``"password: ..."``), or None."""
    if not isinstance(password, str) or len(password) < MIN_PASSWORD_LENGTH:
        return f"password: at least {MIN_PASSWORD_LENGTH} characters"
    if len(password) > MAX_PASSWORD_LENGTH:
        return f"password: at most {MAX_PASSWORD_LENGTH} characters"
    if len(set(password)) < 5 or _is_sequence(password):
        return "password: too simple (mostly a run like 123456 or abcdef, or a few characters)"
    if _is_common(password):
        return "password: too common (it is, or is made from, a well-known password)"
    if username and len(username) >= 3 and username.lower() in password.lower():
        return "password: must not contain the user name"
    return None


def check_password(password: str, *, username: str | None = None) -> None:
    """Refuse ``password`` as a new password unless it follows the rules (module docstring).

    Raises:
        SessionsError: ``password: ...`` saying which rule.
    """
    problem = password_problem(password, username=username)
    if problem is not None:
        raise SessionsError(problem)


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
            role not in :data:`ROLES`, a password that breaks the rules
            (:func:`check_password`).
    """
    _check_username(username)
    if role not in ROLES:
        raise SessionsError(f"role: {role!r} is not one of {', '.join(ROLES)}")
    one_time = password is None
    if password is None:
        password = secrets.token_urlsafe(12)
    with db.session() as session:
        if session.scalar(select(Account).where(Account.username == username)) is not None:
            raise SessionsError(f"username: {username!r} is taken")
        if not one_time:  # a random one-time password (16 characters) follows the rules
            check_password(password, username=username)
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
        SessionsError: no such account, or a password that breaks the rules
            (:func:`check_password`).
    """
    check_password(password, username=username)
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


# --------------------------------------------------------------------------- #
# The login throttle
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class ThrottleSchedule:
    """How failed logins delay the next attempt (module docstring).

    After the ``n``-th failure in a row the next attempt waits :meth:`delay_s`: nothing
    while ``n <= free_failures``, then ``first_delay_s``, doubling with each further
    failure up to ``max_delay_s``. A count whose last failure is ``forget_after_s`` old
    starts again from nothing.
    """

    free_failures: int
    first_delay_s: float
    max_delay_s: float
    forget_after_s: float

    def delay_s(self, failures: int) -> float:
        """The wait after ``failures`` failures in a row, s."""
        if failures <= self.free_failures:
            return 0.0
        exponent = min(failures - self.free_failures - 1, 30)  # 2**30 s: past any cap
        return min(self.first_delay_s * 2.0**exponent, self.max_delay_s)


ACCOUNT_SCHEDULE = ThrottleSchedule(
    free_failures=4, first_delay_s=1.0, max_delay_s=900.0, forget_after_s=3600.0
)
"""One account name: 4 mistakes cost nothing (a person with caps lock on), then 1 s, 2 s,
4 s, ... 15 min: about 100 guesses a day at most, and never more than 15 min for its
owner to wait (the engineer can unlock it sooner)."""
ADDRESS_SCHEDULE = ThrottleSchedule(
    free_failures=20, first_delay_s=1.0, max_delay_s=900.0, forget_after_s=3600.0
)
"""One client address: 20 failures before it waits (the clinic's people may share one
computer or one address), then the same doubling: trying many accounts from one place
is throttled too."""


@dataclass(frozen=True)
class LoginBlocked:
    """A login attempt refused by the throttle: which count, how long to wait."""

    kind: ThrottleKind
    retry_after_s: float
    failures: int

    @property
    def message(self) -> str:
        """What the login page says."""
        wait = _duration_text(self.retry_after_s)
        if self.kind is ThrottleKind.ACCOUNT:
            return (f"Too many failed logins for this account: try again in {wait} "
                    "(an engineer can unlock it now).")  # fmt: skip
        return f"Too many failed logins from this computer: try again in {wait}."


@dataclass(frozen=True)
class ThrottleState:
    """An account name's count: failures in a row and until when the next attempt waits."""

    failures: int
    blocked_until: datetime | None


def _duration_text(seconds: float) -> str:
    seconds = max(1, int(-(-seconds // 1)))  # whole seconds, up
    if seconds < 120:
        return f"{seconds} s"
    return f"{-(-seconds // 60)} min"


def _throttle_keys(username: str | None, address: str | None) -> list[tuple[ThrottleKind, str]]:
    keys = []
    if username:
        keys.append((ThrottleKind.ACCOUNT, username[:64]))
    if address:
        keys.append((ThrottleKind.ADDRESS, address[:64]))
    return keys


def _schedule(kind: ThrottleKind) -> ThrottleSchedule:
    return ACCOUNT_SCHEDULE if kind is ThrottleKind.ACCOUNT else ADDRESS_SCHEDULE


def login_blocked(
    db: Database, username: str | None, address: str | None, *, now: datetime | None = None
) -> LoginBlocked | None:
    """Whether an attempt for ``username`` from ``address`` must wait; None if it may be
    checked now.

    A refused attempt is counted (``refused``) and the first one of each block audited
    (``login.throttled``): a flood of attempts writes one audit entry per block.
    """
    now = now or utc_now()
    keys = _throttle_keys(username, address)
    if not keys:
        return None
    which = or_(*[(LoginThrottle.kind == kind.value) & (LoginThrottle.name == name)
                  for kind, name in keys])  # fmt: skip
    with db.session() as session:
        rows = session.scalars(
            select(LoginThrottle).where(which, LoginThrottle.blocked_until > now)
        ).all()
        if not rows:
            return None
        row = max(rows, key=lambda r: r.blocked_until)
        blocked = LoginBlocked(
            ThrottleKind(row.kind), (row.blocked_until - now).total_seconds(), row.failures
        )
        for other in rows:
            if other.refused == 0:
                record(session, (username or "(none)")[:32], "login.throttled", other.name,
                       {"kind": other.kind, "name": other.name, "failures": other.failures,
                        "blocked_until": other.blocked_until.isoformat()},
                       remote=address)  # fmt: skip
            other.refused += 1
    return blocked


def record_login_failure(
    db: Database, username: str | None, address: str | None, *, now: datetime | None = None
) -> dict[str, int]:
    """Count a failed login for ``username`` and ``address`` and set when the next attempt
    may come (:class:`ThrottleSchedule`); returns the failures in a row of each kind.

    Each count is one atomic ``UPDATE`` (then an ``INSERT`` for a first failure), so that
    two attempts at once both count.
    """
    now = now or utc_now()
    counts: dict[str, int] = {}
    for kind, name in _throttle_keys(username, address):
        try:
            counts[kind.value] = _count_failure(db, kind, name, now)
        except IntegrityError:  # another attempt made the first row at the same time
            counts[kind.value] = _count_failure(db, kind, name, now)
    return counts


def _count_failure(db: Database, kind: ThrottleKind, name: str, now: datetime) -> int:
    schedule = _schedule(kind)
    forgotten = now - timedelta(seconds=schedule.forget_after_s)
    where = (LoginThrottle.kind == kind.value, LoginThrottle.name == name)
    with db.session() as session:
        changed = session.execute(
            update(LoginThrottle).where(*where).values(
                failures=case((LoginThrottle.last_failure_at < forgotten, 1),
                              else_=LoginThrottle.failures + 1),
                last_failure_at=now,
            )
        ).rowcount  # fmt: skip
        if not changed:
            session.add(LoginThrottle(kind=kind.value, name=name, failures=1,
                                      last_failure_at=now, refused=0))  # fmt: skip
            session.flush()
        row = session.scalar(select(LoginThrottle).where(*where))
        delay_s = schedule.delay_s(row.failures)
        row.blocked_until = now + timedelta(seconds=delay_s) if delay_s > 0 else None
        row.refused = 0
        return row.failures


def record_login_success(db: Database, username: str) -> None:
    """A login of ``username`` succeeded: its count starts again (the address's does not:
    an attacker with an account of their own must not clear it between guesses)."""
    with db.session() as session:
        row = session.get(LoginThrottle, (ThrottleKind.ACCOUNT.value, username))
        if row is not None:
            session.delete(row)


def unlock_account(db: Database, username: str, *, by: str, remote: str | None = None) -> int:
    """An engineer clears ``username``'s failed logins (it may log in at once); returns how
    many there were. Audited (``account.unlock``).

    Raises:
        SessionsError: no such account.
    """
    with db.session() as session:
        if session.scalar(select(Account).where(Account.username == username)) is None:
            raise SessionsError(f"username: no account {username!r}")
        row = session.get(LoginThrottle, (ThrottleKind.ACCOUNT.value, username))
        failures = 0 if row is None else row.failures
        if row is not None:
            session.delete(row)
        record(session, by, "account.unlock", username, {"failures": failures}, remote=remote)
    return failures


def throttle_states(db: Database, *, now: datetime | None = None) -> dict[str, ThrottleState]:
    """The account names with failed logins still counted: ``{username: ThrottleState}``
    (``blocked_until`` None when the next attempt need not wait)."""
    now = now or utc_now()
    with db.session() as session:
        rows = session.scalars(
            select(LoginThrottle).where(LoginThrottle.kind == ThrottleKind.ACCOUNT.value)
        ).all()
    out = {}
    for row in rows:
        if row.last_failure_at < now - timedelta(seconds=ACCOUNT_SCHEDULE.forget_after_s):
            continue
        blocked = row.blocked_until if row.blocked_until and row.blocked_until > now else None
        out[row.name] = ThrottleState(row.failures, blocked)
    return out
