"""Server test configuration: databases (SQLite + PostgreSQL) and the ``env`` app fixture.

(``pytest_plugins`` is only allowed in the root conftest, so the fixtures are imported here.)
"""

from tests.fixtures.postgres import (  # noqa: F401  (fixtures)
    _postgres_template,
    _sqlite_template,
    database_url,
    empty_database_url,
    postgres_server,
    postgres_url,
)
from tests.server.helpers import env  # noqa: F401
