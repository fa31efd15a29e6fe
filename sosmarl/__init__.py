"""The ``sosmarl`` application: the ``sosmarl`` command line, which calls the packages that hold the system.

``sosmarl.cli`` parses the command line and hands it to one module per
command under ``sosmarl.commands`` (``scenarios``, ``render``, ``train``,
``eval``, ``runs``, ``dashboard``, ``serve-env``, ``serve-policy``,
``compare``); ``sosmarl.preflight`` checks a command's inputs before any work
starts, and ``sosmarl.errors`` holds the command line's own ``UserError``.
What more than one command uses sits beside them, never inside a command:
``sosmarl.policy_files`` (a trained policy from any file a run leaves),
``sosmarl.playback`` (episodes played and drawn), ``sosmarl.dashboard`` and
``sosmarl.dashboard_episode`` (the run store's web page and its picture).

The system lives in the packages the commands call, from the top level down
(docs/INTERFACES.md, "Levels"): ``actors`` (the Ray actors and the wiring of a
training run) and ``serving`` (the policy service), ``runstore`` (the run
store), ``learner`` (the maths that learns), ``env_server`` (the world),
``protos`` (the gRPC wire) and ``common`` (the base helpers).
"""
