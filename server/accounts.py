"""Accounts: sign-up, login checks and password changes (the rules; the HTTP layer is ``api/auth.py``).

Usernames are 3-64 characters of letters, digits, ``.``, ``_`` and ``-`` and are public (they name
leaderboard rows); control characters are refused (not stripped) and names that could pass for
the operator are reserved (:mod:`server.password_policy`). E-mail is stored for contact only (no
verification, not unique). Passwords are normalised to NFKC, must pass
:func:`server.password_policy.password_problem` and are hashed by ``server.passwords``.
"""

from __future__ import annotations

import re

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.models import User, utcnow
from server.password_policy import has_control, normalise, password_problem, reserved_name
from server.passwords import HashSlot, hash_password, needs_rehash, verify_password
from server.security import end_sessions
from server.settings import Settings

USERNAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{2,63}")
EMAIL_RE = re.compile(r"^[^@\s]{1,64}@[^@\s]+\.[^@\s]+$")
INVALID_LOGIN = "invalid username or password"


class AccountError(ValueError):
    """A sign-up / password request that breaks a rule (the message says which)."""


def check_username(name: str, *, new: bool = False) -> str:
    """``name`` when it is a valid user name (``new``: also not a reserved one, for sign-up)."""
    name = name or ""
    if has_control(name):
        raise AccountError("username must not contain control characters (newlines, tabs, NUL, ...)")
    name = name.strip(" ")
    if not USERNAME_RE.fullmatch(name):
        raise AccountError("username must be 3-64 characters: letters, digits, '.', '_' or '-' (starting with a letter or digit)")
    if new and reserved_name(name):
        raise AccountError(f"username {name!r} is reserved (it could pass for the site's operator); choose another")
    return name


def check_email(email: str) -> str:
    email = (email or "").strip()
    if len(email) > 254 or not EMAIL_RE.match(email):
        raise AccountError("e-mail address is not valid")
    return email


def check_password(password: str, settings: Settings, username: str = "") -> str:
    """The NFKC form of ``password`` when it is acceptable as a new password, else AccountError."""
    if not isinstance(password, str):
        raise AccountError("password must be a string")
    password = normalise(password)
    problem = password_problem(password, settings.password_min_length, username)
    if problem:
        raise AccountError(problem)
    return password


def find_user(session: Session, name: str) -> User | None:
    """The user called ``name`` (case-insensitive, so look-alike names cannot be registered)."""
    return session.scalar(select(User).where(func.lower(User.name) == (name or "").strip().lower()))


def check_sign_up(session: Session, name: str, email: str, password: str, settings: Settings) -> tuple[str, str, str]:
    """The sign-up rules, none of which needs a hash (checked before hashing): the name, e-mail
    and NFKC password to store, else :class:`AccountError`."""
    name = check_username(name, new=True)
    email = check_email(email)
    password = check_password(password, settings, name)
    if find_user(session, name) is not None:
        raise AccountError(f"username {name!r} is taken")
    return name, email, password


def sign_up(session: Session, name: str, email: str, password: str, settings: Settings,
            password_hash: str | None = None) -> User:
    """Create an account (active at once unless ``settings.signup_requires_approval``).
    ``password_hash``: the NFKC password hashed already (the HTTP layer awaits the hashing pool)."""
    name, email, password = check_sign_up(session, name, email, password, settings)
    user = User(name=name, email=email, password_hash=password_hash or hash_password(password, settings), is_admin=False,
                is_approved=not settings.signup_requires_approval, is_disabled=False, password_changed_at=utcnow())
    session.add(user)
    session.flush()
    return user


def check_login(session: Session, name: str, password: str, settings: Settings) -> User | None:
    """The user when ``name``/``password`` match, else None (same work for unknown names).

    The password is compared in NFKC. Hashes stored before passwords were normalised hold the form
    as typed: when that differs from NFKC it is tried second, and on success the hash is replaced
    by the NFKC one (so either form logs in from then on)."""
    user = find_user(session, name)
    typed = password or ""
    canonical = normalise(typed)
    stored = user.password_hash if user is not None else None
    ok = verify_password(stored, canonical, settings)
    # unknown names take the second (dummy) verification too: no timing gap tells names apart
    legacy = not ok and canonical != typed and verify_password(stored, typed, settings)
    if not (ok or legacy):
        return None
    assert user is not None and user.password_hash is not None
    if legacy or needs_rehash(user.password_hash, settings):
        user.password_hash = hash_password(canonical, settings)
    return user


async def check_login_async(user: User | None, password: str, settings: Settings, slot: HashSlot) -> bool:
    """:func:`check_login`'s rules for a user already looked up, the hashes awaited in ``slot``
    (the HTTP layer's form: no request thread waits for a hash). True when the password matches;
    the hash is then replaced when it was stored in the typed form or with other parameters."""
    typed = password or ""
    canonical = normalise(typed)
    stored = user.password_hash if user is not None else None
    ok = await slot.verify(stored, canonical)
    # unknown names take the second (dummy) verification too: no timing gap tells names apart
    legacy = not ok and canonical != typed and await slot.verify(stored, typed)
    if not (ok or legacy):
        return False
    assert user is not None and user.password_hash is not None
    if legacy or needs_rehash(user.password_hash, settings):
        user.password_hash = await slot.hash(canonical)
    return True


def set_password(session: Session, user: User, password: str, settings: Settings,
                 password_hash: str | None = None) -> int:
    """Store a new password and end all of ``user``'s sessions; returns how many sessions ended.
    ``password_hash``: the NFKC password hashed already."""
    password = check_password(password, settings, user.name)
    user.password_hash = password_hash or hash_password(password, settings)
    user.password_changed_at = utcnow()
    return end_sessions(session, user)
