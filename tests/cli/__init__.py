"""Tests of the command-line tools. A package so that its helper is one module, imported as
``cli.toolproc`` everywhere (tests/conftest.py, tests/bus, tests/hil): without this file pytest
put tests/cli on sys.path too, and ``import toolproc`` loaded it a second time."""
