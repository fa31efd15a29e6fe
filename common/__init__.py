"""The base level: generic helpers that every package of the project may import, and that import none of them.

``common.input_error`` (``InputError``, the base of every bad-input error the command line catches),
``common.atomic`` (the one atomic-write helper), ``common.seeds`` (the named seed streams) and
``common.config_model`` and ``common.config_io`` (the frozen pydantic base of every config section, and
its strict loader). Each uses the standard library, numpy, PyYAML or pydantic only, so that the world, the wire, the learner, the run store and the service can
share them without an import back up the stack (docs/INTERFACES.md, "Levels"; the contract in pyproject.toml).
"""
