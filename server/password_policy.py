"""What a new password must be (sign-up, password change, admin reset) and what a user name may not be.

Passwords are compared and hashed in Unicode NFKC (:func:`normalise`), so the same characters typed
as composed or decomposed forms (macOS vs. Windows keyboards) are the same password. A password is
refused when it is shorter than ``Settings.password_min_length`` or longer than
:data:`MAX_PASSWORD`, holds control characters, has fewer than :data:`MIN_DISTINCT` different
characters (``aaaaaaaaaa``, ten spaces), is a run of one repeated block (``12121212``) or a keyboard
or alphabet walk (``1234567890``, ``qwertyuiop``), or is a common password — after lower-casing,
undoing common letter-for-digit swaps and dropping digits and symbols at the ends, so
``Password123!`` and ``p@ssw0rd2024`` count as ``password`` — or is the user name.

Why a rule and a short block-list rather than a strength estimator such as ``zxcvbn``: the Python
port has had no release since 2019, and the attacks the rule must stop here are online guesses,
which the log-in limits bound anyway; what matters is that the guesses an attacker tries first
(the most common passwords and their decorated forms) never work. The list below is a few hundred
of the passwords that top every published leak analysis, written out here (not copied from a file).

User names that could pass for the operator (``admin``, ``root``, ``support``, ...) are refused at
sign-up after folding look-alikes: case, ``. _ -`` separators, and digits used as letters
(``adm1n``, ``r00t``, ``4dmin``). The CLI (an operator) may still create any name.
"""

from __future__ import annotations

import re
import unicodedata

MAX_PASSWORD = 1024
#: fewest different characters a password must hold
MIN_DISTINCT = 5

_COMMON = ["password", "passw0rd", "passwort", "motdepasse", "contrasena", "wachtwoord", "salasana", "haslo", "parola", "senha", "123456", "1234567", "12345678", "123456789", "1234567890", "0123456789", "987654321", "0987654321", "111111", "000000", "123123", "654321", "666666", "121212", "112233", "159753", "147258369", "123321", "789456", "456789", "741852963", "102030", "101010", "qwerty", "qwertyuiop", "qwertz", "qwertzuiop", "azerty", "azertyuiop", "asdfgh", "asdfghjkl", "zxcvbn", "zxcvbnm", "qazwsx", "qweasd", "qweasdzxc", "1qaz2wsx", "1q2w3e", "1q2w3e4r", "1q2w3e4r5t", "zaq12wsx", "asdf", "qwer", "abc", "abcd", "abcde", "abcdef", "abcdefg", "abcdefgh", "abcdefghij", "abc123", "abcd1234", "a1b2c3", "a1b2c3d4", "aa123456", "iloveyou", "loveyou", "love", "letmein", "welcome", "welcomehome", "hello", "hellothere", "helloworld", "monkey", "dragon", "master", "shadow", "sunshine", "princess", "football", "baseball", "basketball", "soccer", "hockey", "superman", "batman", "spiderman", "starwars", "pokemon", "freedom", "whatever", "trustno1", "trustnoone", "secret", "secretpassword", "changeme", "changeit", "default", "guest", "login", "logmein", "access", "admin", "administrator", "root", "toor", "user", "username", "test", "tester", "testing", "demo", "sample", "example", "temp", "temporary", "nothing", "none", "null", "qwerty123", "password1", "password123", "iloveyou1", "michael", "jennifer", "jordan", "hunter", "ranger", "buster", "thomas", "robert", "daniel", "charlie", "andrew", "joshua", "matthew", "ashley", "jessica", "amanda", "michelle", "nicole", "summer", "winter", "spring", "autumn", "flower", "computer", "internet", "google", "facebook", "twitter", "microsoft", "apple", "samsung", "cisco", "oracle", "linux", "windows", "ubuntu", "server", "database", "mysql", "postgres", "redis", "docker", "github", "gitlab", "suctionboard", "suctionnet", "graspnet", "benchmark", "leaderboard", "robot", "robotics", "suction", "gripper", "grasp", "vacuum", "research", "student", "university", "professor", "science", "engineer", "engineering", "cheese", "cookie", "chocolate", "pepper", "banana", "orange", "purple", "killer", "pussy", "fuckyou", "fuckoff", "asshole", "bitch", "biteme", "696969", "ginger", "hannah", "harley", "jordan23", "lakers", "maggie", "mustang", "ferrari", "porsche", "corvette", "mercedes", "yankees", "cowboys", "eagles", "steelers", "packers", "liverpool", "chelsea", "arsenal", "barcelona", "realmadrid", "juventus", "bayern", "manchester", "united", "tigger", "zaq1xsw2", "qwerty1", "qwerty12", "qwerty1234", "asdf1234", "zxcv1234", "pass", "pass123", "pass1234", "passpass", "mypassword", "yourpassword", "newpassword", "oldpassword", "nopassword", "mysecret", "letmein1", "welcome1", "admin123", "admin1234", "root123", "rootroot", "adminadmin", "administrator1", "superuser", "supervisor", "support", "sysadmin", "system", "manager", "office", "business", "company", "private", "personal", "family", "friends", "forever", "lovely", "beautiful", "angel", "baby", "babygirl", "sweet", "sweetheart", "precious", "blessed", "jesus", "christ", "god", "heaven", "matrix", "trinity", "neo", "merlin", "wizard", "magic", "gandalf", "frodo", "hobbit", "zelda", "mario", "sonic", "minecraft", "fortnite", "roblox", "warcraft", "diablo", "starcraft", "counterstrike", "playstation", "xbox", "nintendo"]
COMMON_PASSWORDS = frozenset(_COMMON)

#: user names refused at sign-up (compared after :func:`fold_name`)
RESERVED_NAMES = frozenset(["admin", "administrator", "admins", "adm", "root", "superuser", "su", "sudo", "sysadmin", "system", "sys", "support", "helpdesk", "help", "staff", "moderator", "mod", "operator", "owner", "webmaster", "postmaster", "hostmaster", "abuse", "security", "official", "suctionboard", "suctionnet", "server", "api", "cli", "anonymous", "nobody", "null", "none", "guest", "info", "noreply"])
#: folded prefixes refused as well (``admin2``, ``adm1n-team``, ``administrator-x``); other reserved
#: names are refused alone or with trailing digits (``root``, ``r00t1``)
RESERVED_PREFIXES = ("admin", "sysadmin", "superuser", "suctionboard", "moderator")

_LEET = str.maketrans({"0": "o", "1": "i", "3": "e", "4": "a", "5": "s", "7": "t", "8": "b", "@": "a", "$": "s",
                       "!": "i", "|": "l"})
_KEYBOARD_ROWS = ("1234567890", "qwertyuiop", "asdfghjkl", "zxcvbnm", "abcdefghijklmnopqrstuvwxyz",
                  "qwertzuiop", "azertyuiop", "yxcvbnm")


def normalise(password: str) -> str:
    """The form passwords are compared and hashed in (Unicode NFKC)."""
    return unicodedata.normalize("NFKC", password)


def has_control(text: str) -> bool:
    """True when ``text`` holds a C0/C1 control character (NUL, newline, tab, DEL, ...)."""
    return any(unicodedata.category(c) == "Cc" for c in text)


def _is_walk(s: str) -> bool:
    """A run along a keyboard row or the alphabet, forwards or backwards (at least 4 characters)."""
    if len(s) < 4:
        return False
    return any(s in row or s in row[::-1] for row in _KEYBOARD_ROWS)


def _is_repeated_block(s: str) -> bool:
    """``s`` is one block of at most half its length repeated (``abcabcabc``, ``12121212``)."""
    return re.fullmatch(r"(.{1,%d}?)\1+" % max(1, len(s) // 2), s, flags=re.DOTALL) is not None


def _cores(password: str) -> set[str]:
    """Forms compared with the block-list: lower case, letters for digits, digits and symbols
    trimmed from both ends."""
    low = password.lower()
    forms = {low, low.translate(_LEET), low.replace("1", "l").translate(_LEET)}
    for f in list(forms):
        forms.add(re.sub(r"^[\W\d_]+|[\W\d_]+$", "", f))
        forms.add(re.sub(r"[\W_]+", "", f))
    low_trimmed = re.sub(r"^[\W_]+|[\W\d_]+$", "", low)  # keep leading digits: 123456!
    forms.add(low_trimmed)
    return {f for f in forms if f}


def password_problem(password: str, min_length: int, username: str = "") -> str | None:
    """Why ``password`` (already normalised) is refused as a new password, or None."""
    if not (min_length <= len(password) <= MAX_PASSWORD):
        return f"password must be {min_length}-{MAX_PASSWORD} characters"
    if has_control(password):
        return "password must not contain control characters"
    if len(set(password)) < MIN_DISTINCT:
        return f"password is too simple: use at least {MIN_DISTINCT} different characters"
    compact = password.lower().replace(" ", "")
    if _is_repeated_block(compact) or _is_walk(compact):
        return "password is too simple: no repeated blocks or keyboard runs"
    if username and username.lower() in {c for c in _cores(password)} | {password.lower()}:
        return "password must differ from the username"
    if _cores(password) & COMMON_PASSWORDS:
        return "password is too common: it is one of the first a guesser tries"
    return None


def fold_name(name: str) -> set[str]:
    """The look-alike forms of a user name: lower case without ``. _ -``, digits read as letters."""
    base = re.sub(r"[._-]+", "", name.lower())
    return {base, base.translate(_LEET), base.replace("1", "l").translate(_LEET)}


def reserved_name(name: str) -> bool:
    """True when ``name`` could pass for the operator or the service (see the module docstring)."""
    for form in fold_name(name):
        stripped = form.rstrip("0123456789")
        if form in RESERVED_NAMES or stripped in RESERVED_NAMES or form.startswith(RESERVED_PREFIXES):
            return True
    return False
