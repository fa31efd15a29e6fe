"""Tests of the base level ``common`` (atomic writes, seed streams)."""
