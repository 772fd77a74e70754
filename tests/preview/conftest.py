"""GL fixtures: one EGL context per session; skipped without GL unless TEXBAKE_REQUIRE_GL=1."""

import os

import pytest


@pytest.fixture(scope="session")
def gl_context():
    from texbake.errors import PreviewUnavailableError
    from texbake.preview import gl

    try:
        return gl.context()
    except PreviewUnavailableError as exc:
        if os.environ.get("TEXBAKE_REQUIRE_GL") == "1":
            pytest.fail(f"GL required but unavailable: {exc}")
        pytest.skip(str(exc))


@pytest.fixture
def ctx(gl_context):
    """The context, with GL_NO_ERROR asserted before and after each test."""
    assert gl_context.error == "GL_NO_ERROR"
    yield gl_context
    assert gl_context.error == "GL_NO_ERROR"
