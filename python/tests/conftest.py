"""Shared test helpers."""

import importlib
import os

import pytest


def need(module: str):
    """``module``, or a skip where it is not installed; with ``TENON_PY_TESTS_NEED_ALL=1``
    (the test command sets it) a missing module is a failure, so nothing is skipped there."""
    if os.environ.get("TENON_PY_TESTS_NEED_ALL") == "1":
        return importlib.import_module(module)
    return pytest.importorskip(module)
