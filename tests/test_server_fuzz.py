"""schemathesis over the server's OpenAPI schema, with the token: no 5xx, every response conforming.

Loaded with ``schemathesis.openapi.from_asgi`` (schemathesis 4.32's pytest fixture loader,
``from_fixture``, fails on pytest 9.2; ``from_asgi`` works). The app is built with the cheap
factory defaults: the loop process starts only if a fuzzed request is a valid, feasible session,
and then it runs like any other (one at a time; the rest get 409).
"""

from __future__ import annotations

import atexit
import json
import shutil
import tempfile
from pathlib import Path

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, settings  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (content_type_conformance, response_headers_conformance,  # noqa: E402
                                               response_schema_conformance, status_code_conformance)

from app.server import create_app  # noqa: E402
from app.server.models import SessionRequest  # noqa: E402

TOKEN = "fuzz-token-0123456789abcdef"
_DIR = Path(tempfile.mkdtemp(prefix="airgait-fuzz-"))
atexit.register(shutil.rmtree, _DIR, True)
APP = create_app(_DIR, token=TOKEN, allowed_hosts=("testserver",))


@schemathesis.serializer("text/csv")
def _csv(ctx, value):  # uploads are CSV text
    return value.encode("utf-8", "surrogatepass") if isinstance(value, str) else bytes(str(value), "utf-8")


schema = schemathesis.openapi.from_asgi("/openapi.json", APP)
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_headers_conformance,
          response_schema_conformance]


@schema.parametrize()
@settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_api_conforms_and_never_fails(case):
    case.call_and_validate(headers={"Authorization": f"Bearer {TOKEN}"}, checks=CHECKS)


def test_no_session_started_without_a_valid_feasible_body():
    """Every session the fuzzing started came from a body that validates and passes the checks."""
    manager = getattr(APP.state, "manager", None)
    if manager is None:
        pytest.skip("the fuzz run did not start the app")
    manager.emergency_stop()
    manager.wait_idle(10.0)
    for folder in _DIR.iterdir():
        server = folder / "session.json"
        if not server.exists():
            continue
        request = SessionRequest.model_validate(json.loads(server.read_text())["request"])
        _, _, _, _, report, _ = manager.build(request)
        assert report.ok, folder.name
