"""The run store: where runs, their workers' heartbeats, published policies and evaluations live
outside one process, so that ``sosmarl runs``, the dashboard, ``eval`` and a policy server can see a run
while it goes (docs/OPERATIONS.md).

``runstore.base`` is the interface, ``runstore.local`` (files under the runs folder, the default) and
``runstore.redis_store`` its two backends, ``runstore.buffered`` the wrapper that keeps a training run going
while a backend is away, ``runstore.recorder`` the hooks the training driver calls. Importing this package
does nothing: no connection is opened before ``runstore.url.open_store`` is called.
"""
