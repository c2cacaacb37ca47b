"""Server test configuration: databases (SQLite + PostgreSQL) and the ``env`` app fixture.

The database fixtures come from ``tests.fixtures.postgres`` (a plugin of the root conftest).
"""

from tests.server.helpers import env  # noqa: F401 -- pytest fixtures imported for their names (and helpers re-exported)
