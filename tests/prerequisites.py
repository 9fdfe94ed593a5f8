"""Tests whose prerequisites a machine may lack (Chromium, a SLURM cluster as root, a C
compiler): skipped on such a machine, a failure in CI (``CI=true``), which provides them all.

:func:`require` is the one way such a test says what it needs; ``tests/conftest.py`` turns
every skip into a failure when :func:`in_ci` (so also ``pytest.skip`` and ``importorskip``
calls that do not go through :func:`require`).
"""

from __future__ import annotations

import os

import pytest

BROWSER_HINT = ("get the browser tests with `sudo make browser` "
                "(or `sudo apt-get install -y chromium`)")
"""How to get Chromium on a Debian machine (the Makefile's ``browser`` target as root)."""


def in_ci() -> bool:
    """Is this a CI run (``CI`` set to ``true``, ``1`` or ``yes``, as CI services set it)?"""
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def require(available: object, what: str, how: str) -> None:
    """Skip the calling test unless ``available`` is truthy; in CI fail instead.

    ``what`` names the prerequisite (``"chromium"``), ``how`` says how to get it; both make
    the one-line message.
    """
    if available:
        return
    message = f"{what} not available: {how}"
    if in_ci():
        pytest.fail(f"CI=true: {message} (CI provides it, so this test must run)",
                    pytrace=False)
    pytest.skip(message)
