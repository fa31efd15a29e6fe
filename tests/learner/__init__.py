"""Tests of ``learner``."""
