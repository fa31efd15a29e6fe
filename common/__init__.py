"""The base level: generic helpers that every package of the project may import, and that import none of them.

``common.input_error`` (``InputError``, the base of every bad-input error the command line catches),
``common.atomic`` (the one atomic-write helper) and ``common.seeds`` (the named seed streams). Each uses the
standard library and numpy only, so that the world, the wire, the learner and the service can share them
without an import back up the stack (docs/INTERFACES.md, "Levels"; the contract in pyproject.toml).
"""
