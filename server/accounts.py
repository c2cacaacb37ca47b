"""Accounts: sign-up, login checks and password changes (the rules; the HTTP layer is ``api/auth.py``).

Usernames are 3-64 characters of letters, digits, ``.``, ``_`` and ``-`` and are public (they name
leaderboard rows). E-mail is stored for contact only (no verification, not unique). Passwords are
``Settings.password_min_length``-1024 characters, hashed by ``server.passwords``.
"""

from __future__ import annotations

import re

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.models import User, utcnow
from server.passwords import hash_password, needs_rehash, verify_password
from server.security import end_sessions
from server.settings import Settings

USERNAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{2,63}$")
EMAIL_RE = re.compile(r"^[^@\s]{1,64}@[^@\s]+\.[^@\s]+$")
MAX_PASSWORD = 1024
INVALID_LOGIN = "invalid username or password"


class AccountError(ValueError):
    """A sign-up / password request that breaks a rule (the message says which)."""


def check_username(name: str) -> str:
    name = (name or "").strip()
    if not USERNAME_RE.match(name):
        raise AccountError("username must be 3-64 characters: letters, digits, '.', '_' or '-' (starting with a letter or digit)")
    return name


def check_email(email: str) -> str:
    email = (email or "").strip()
    if len(email) > 254 or not EMAIL_RE.match(email):
        raise AccountError("e-mail address is not valid")
    return email


def check_password(password: str, settings: Settings, username: str = "") -> str:
    if not isinstance(password, str) or not (settings.password_min_length <= len(password) <= MAX_PASSWORD):
        raise AccountError(f"password must be {settings.password_min_length}-{MAX_PASSWORD} characters")
    if username and password.lower() == username.lower():
        raise AccountError("password must differ from the username")
    return password


def find_user(session: Session, name: str) -> User | None:
    """The user called ``name`` (case-insensitive, so look-alike names cannot be registered)."""
    return session.scalar(select(User).where(func.lower(User.name) == (name or "").strip().lower()))


def check_sign_up(session: Session, name: str, email: str, password: str, settings: Settings) -> None:
    """The sign-up rules that need no hash (raise :class:`AccountError`): checked before hashing."""
    name = check_username(name)
    check_email(email)
    check_password(password, settings, name)
    if find_user(session, name) is not None:
        raise AccountError(f"username {name!r} is taken")


def sign_up(session: Session, name: str, email: str, password: str, settings: Settings,
            password_hash: str | None = None) -> User:
    """Create an account (active at once unless ``settings.signup_requires_approval``).
    ``password_hash``: ``password`` hashed already (the HTTP layer hashes in the pool, awaited)."""
    check_sign_up(session, name, email, password, settings)
    name, email = check_username(name), check_email(email)
    user = User(name=name, email=email, password_hash=password_hash or hash_password(password, settings), is_admin=False,
                is_approved=not settings.signup_requires_approval, is_disabled=False, password_changed_at=utcnow())
    session.add(user)
    session.flush()
    return user


def check_login(session: Session, name: str, password: str, settings: Settings) -> User | None:
    """The user when ``name``/``password`` match, else None (same work for unknown names)."""
    user = find_user(session, name)
    if not verify_password(user.password_hash if user is not None else None, password or "", settings):
        return None
    assert user is not None and user.password_hash is not None
    if needs_rehash(user.password_hash, settings):
        user.password_hash = hash_password(password, settings)
    return user


def set_password(session: Session, user: User, password: str, settings: Settings,
                 password_hash: str | None = None) -> int:
    """Store a new password and end all of ``user``'s sessions; returns how many sessions ended.
    ``password_hash``: ``password`` hashed already."""
    check_password(password, settings, user.name)
    user.password_hash = password_hash or hash_password(password, settings)
    user.password_changed_at = utcnow()
    return end_sessions(session, user)
