"""The OpenAPI document: every reference resolves, every operation lists its problem+json
responses, and schemathesis's generated requests (a bounded number per operation) get no
5xx on SQLite or PostgreSQL."""

from __future__ import annotations

import json
import re

import schemathesis
from hypothesis import HealthCheck, given, settings

from service.api.app import create_app
from service.settings import Settings

EXAMPLES_PER_OPERATION = 6


def test_every_reference_resolves_and_problems_are_documented(tmp_path):
    document = create_app(Settings(data_dir=tmp_path)).openapi()
    text = json.dumps(document)
    refs = set(re.findall(r'"\$ref": "([^"]+)"', text))
    assert refs, "the document has references"
    for ref in refs:
        node = document
        assert ref.startswith("#/"), ref
        for part in ref[2:].split("/"):
            assert part in node, f"{ref} does not resolve"
            node = node[part]
    assert "$defs" not in text
    for path, operations in document["paths"].items():
        for method, operation in operations.items():
            responses = operation["responses"]
            for code in ("4XX", "5XX"):
                content = responses[code]["content"]
                assert list(content) == ["application/problem+json"], (method, path, code)
            if "422" in responses:
                assert list(responses["422"]["content"]) == ["application/problem+json"]
    assert document["components"]["schemas"]["Problem"]["required"] == [
        "type",
        "title",
        "status",
        "detail",
    ]


def test_generated_requests_get_no_server_error(backend):
    # schemathesis starts (and keeps) the app's lifespan itself
    schema = schemathesis.openapi.from_asgi("/openapi.json", create_app(backend.settings()))
    server_errors = []
    operations = 0
    for result in schema.get_all_operations():
        operation = result.ok()
        operations += 1

        @given(case=operation.as_strategy())
        @settings(
            max_examples=EXAMPLES_PER_OPERATION,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def probe(case):
            response = case.call()
            if response.status_code >= 500:
                server_errors.append((case.method, case.formatted_path, response.status_code))

        probe()
    assert operations >= 20
    assert server_errors == []
