"""Tests of the Python client SDK (clients/python) against real servers."""
