"""Root test configuration: paths to the read-only golden data and shared dataset fixtures."""

pytest_plugins = ["tests.fixtures.datasets", "tests.fixtures.postgres", "tests.fixtures.services"]
