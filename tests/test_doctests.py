"""The examples in module docstrings are part of the documentation: they must run."""

import doctest
import importlib

import pytest

MODULES = ["engine.schema", "engine.clock", "components.particles"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name))
    assert result.attempted > 0 and result.failed == 0
