"""Tests of ``actors``."""
