"""Tests of the ``sosmarl`` command line and the application code beside its commands."""
