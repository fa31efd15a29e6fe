"""The test suite, one package per part of the project (imported by package path: ``tests.wire.wire_helpers``)."""
