"""Property-based requests generated from the OpenAPI schema: never a 5xx, errors are JSON ``detail``."""

from __future__ import annotations

import schemathesis
from hypothesis import HealthCheck, given, settings

from tests.server.helpers import Env, fake_finish, zip_archive

MAX_EXAMPLES = 8


def test_openapi_fuzz_finds_no_server_errors(env: Env) -> None:
    # some data so that generated ids / names sometimes hit real rows
    sid = env.upload(zip_archive(), who="alice").json()["id"]
    fake_finish(env.settings, sid, 10.0)
    app = env.client.app
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    failures: list[str] = []
    operations = [r.ok() for r in schema.get_all_operations()]
    assert len(operations) >= 10
    headers_by_user = [env.auth("admin"), {}]

    for operation in operations:
        @given(case=operation.as_strategy())
        @settings(max_examples=MAX_EXAMPLES, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        def check(case) -> None:  # type: ignore[no-untyped-def]
            for headers in headers_by_user:
                response = case.call(headers={**(case.headers or {}), **headers})
                if response.status_code >= 500:
                    failures.append(f"{case.method} {case.formatted_path}: {response.status_code} {response.text[:200]}")
                elif response.status_code >= 400:
                    body = response.json()
                    if not isinstance(body, dict) or not body.get("detail"):
                        failures.append(f"{case.method} {case.formatted_path}: error without detail: {body}")

        check()
    assert failures == []
