"""Tests of ``runstore``."""
