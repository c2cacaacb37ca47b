"""Root test configuration: the CI policy plugin (no silent skips) and the shared fixtures."""

pytest_plugins = ["tests.fixtures.ci_policy", "tests.fixtures.datasets", "tests.fixtures.postgres", "tests.fixtures.services"]
