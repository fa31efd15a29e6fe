"""The Redis run store (``--run-store redis://[:password@]host:port/db``, ``rediss://`` for TLS).

Keys, for a run ``ID`` (everything under ``sosmarl:``; a database number of its own isolates deployments):

    sosmarl:runs                 sorted set of run ids, scored by start time
    sosmarl:run:ID               hash: record (the JSON of the fixed part), status, stopped_at
    sosmarl:run:ID:summary       hash: figure -> JSON value (merged by each update)
    sosmarl:run:ID:heartbeats    hash: worker -> Unix time
    sosmarl:run:ID:policy        hash: version, data, published_at (the newest policy only)
    sosmarl:run:ID:policy        pub/sub channel: the version number, on each new version
    sosmarl:run:ID:evals         sorted set of JSON records scored by env steps
    sosmarl:run:ID:progress      sorted set of JSON records scored by learner updates

Every write is idempotent, so the buffered writer may send one again after a dropped connection without
duplicating anything: hashes are overwritten, a policy is stored only if its version is newer, and a
record appended at score s first removes the records scored above s (which also drops what a crashed driver
logged past the checkpoint that a resumed run starts from), and for progress records the one at s too (one
record per update count; a final evaluation may share its env steps with a periodic one, so evaluations
keep theirs).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import redis
from redis.backoff import ExponentialBackoff
from redis.retry import Retry

from runstore.base import PublishedPolicy, RunRecord, RunStatus, RunStore, StoreUnavailable

PREFIX = "sosmarl"
PASSWORD_ENV = "SOSMARL_REDIS_PASSWORD"
"""Password used when the URL carries none (keeps it out of shell history and process lists)."""

# Store the policy only when it is newer than the stored one, and tell followers, in one atomic step.
_PUBLISH_SCRIPT = """
local current = tonumber(redis.call('HGET', KEYS[1], 'version') or '-1')
if tonumber(ARGV[1]) <= current then return 0 end
redis.call('HSET', KEYS[1], 'version', ARGV[1], 'data', ARGV[2], 'published_at', ARGV[3])
redis.call('PUBLISH', KEYS[1], ARGV[1])
return 1
"""


def redacted(url: str) -> str:
    """``url`` without its password (for messages and the run registry)."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = f"{parts.username or ''}:***@{parts.hostname}" + (f":{parts.port}" if parts.port else "")
    return urlunsplit(parts._replace(netloc=netloc))


@contextmanager
def _unavailable(where: str) -> Iterator[None]:
    try:
        yield
    except (redis.exceptions.ConnectionError, redis.exceptions.TimeoutError) as err:
        raise StoreUnavailable(f"{where}: {err}") from None


class RedisRunStore(RunStore):
    def __init__(self, url: str, *, socket_timeout: float = 5.0) -> None:
        self.description = f"Redis run store {redacted(url)}"
        password = None if urlsplit(url).password is not None else os.environ.get(PASSWORD_ENV)
        # Few client-side retries: a store that is away must surface quickly, so the buffered writer can hold
        # writes and back off instead of stalling a training run inside the client.
        self.client = redis.Redis.from_url(
            url, password=password, socket_timeout=socket_timeout, socket_connect_timeout=socket_timeout,
            retry=Retry(ExponentialBackoff(cap=0.5, base=0.05), 1),
        )
        self._publish = self.client.register_script(_PUBLISH_SCRIPT)

    def _key(self, run_id: str, part: str = "") -> str:
        return f"{PREFIX}:run:{run_id}" + (f":{part}" if part else "")

    def ping(self) -> None:
        with _unavailable(self.description):
            self.client.ping()

    # -- writes --
    def put_run(self, record: RunRecord) -> None:
        fixed = {k: v for k, v in record.to_json().items() if k not in ("status", "stopped_at", "summary")}
        with _unavailable(self.description):
            pipe = self.client.pipeline(transaction=True)
            pipe.hset(self._key(record.run_id), mapping={
                "record": json.dumps(fixed, default=float), "status": record.status.value,
                "stopped_at": json.dumps(record.stopped_at)})
            if record.summary:
                pipe.hset(self._key(record.run_id, "summary"), mapping=_json_values(record.summary))
            pipe.zadd(f"{PREFIX}:runs", {record.run_id: record.started_at})
            pipe.execute()

    def update_run(self, run_id: str, status: RunStatus | None = None, stopped_at: float | None = None,
                   summary: dict[str, Any] | None = None) -> None:
        fields: dict[str, str] = {}
        if status is not None:
            fields["status"] = status.value
        if stopped_at is not None:
            fields["stopped_at"] = json.dumps(stopped_at)
        with _unavailable(self.description):
            pipe = self.client.pipeline(transaction=True)
            if fields:
                pipe.hset(self._key(run_id), mapping=fields)
            if summary:
                pipe.hset(self._key(run_id, "summary"), mapping=_json_values(summary))
            pipe.execute()

    def heartbeat(self, run_id: str, worker: str, at: float) -> None:
        with _unavailable(self.description):
            self.client.hset(self._key(run_id, "heartbeats"), worker, repr(float(at)))

    def publish_policy(self, run_id: str, version: int, data: bytes, at: float) -> None:
        with _unavailable(self.description):
            self._publish(keys=[self._key(run_id, "policy")], args=[int(version), data, repr(float(at))])

    def _add_scored(self, key: str, score: float, record: dict[str, Any], keep: int | None,
                    unique: bool = False) -> None:
        with _unavailable(self.description):
            pipe = self.client.pipeline(transaction=True)
            pipe.zremrangebyscore(key, score if unique else f"({score}", "+inf")
            pipe.zadd(key, {json.dumps(record, default=float, sort_keys=True): score})
            if keep is not None:
                pipe.zremrangebyrank(key, 0, -keep - 1)
            pipe.execute()

    def add_eval(self, run_id: str, record: dict[str, Any]) -> None:
        self._add_scored(self._key(run_id, "evals"), float(record.get("env_steps", 0)), record, None)

    def add_progress(self, run_id: str, record: dict[str, Any], keep: int) -> None:
        self._add_scored(self._key(run_id, "progress"), float(record.get("updates", 0)), record, keep,
                         unique=True)

    # -- reads --
    def runs(self) -> list[RunRecord]:
        with _unavailable(self.description):
            ids = [i.decode() for i in self.client.zrange(f"{PREFIX}:runs", 0, -1)]
        records = [self.run(i) for i in ids]
        return [r for r in records if r is not None]

    def run(self, run_id: str) -> RunRecord | None:
        with _unavailable(self.description):
            pipe = self.client.pipeline(transaction=False)
            pipe.hgetall(self._key(run_id))
            pipe.hgetall(self._key(run_id, "summary"))
            main, summary = pipe.execute()
        if b"record" not in main:
            return None
        return RunRecord.from_json({
            **json.loads(main[b"record"]), "status": main[b"status"].decode(),
            "stopped_at": json.loads(main.get(b"stopped_at", b"null")),
            "summary": {k.decode(): json.loads(v) for k, v in summary.items()},
        })

    def heartbeats(self, run_id: str) -> dict[str, float]:
        with _unavailable(self.description):
            beats = self.client.hgetall(self._key(run_id, "heartbeats"))
        return {k.decode(): float(v) for k, v in beats.items()}

    def policy_version(self, run_id: str) -> int:
        with _unavailable(self.description):
            version = self.client.hget(self._key(run_id, "policy"), "version")
        return -1 if version is None else int(version)

    def latest_policy(self, run_id: str) -> PublishedPolicy | None:
        with _unavailable(self.description):
            fields = self.client.hgetall(self._key(run_id, "policy"))
        if b"version" not in fields:
            return None
        return PublishedPolicy(int(fields[b"version"]), bytes(fields[b"data"]), float(fields[b"published_at"]))

    def wait_for_policy(self, run_id: str, after_version: int, timeout: float) -> PublishedPolicy | None:
        deadline = time.monotonic() + timeout
        with _unavailable(self.description):
            pubsub = self.client.pubsub(ignore_subscribe_messages=True)
            try:
                pubsub.subscribe(self._key(run_id, "policy"))
                # Subscribed first, then read: a version published in between is not missed.
                while True:
                    if self.policy_version(run_id) > after_version:
                        return self.latest_policy(run_id)
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return None
                    pubsub.get_message(timeout=min(left, 1.0))
            finally:
                pubsub.close()

    def evals(self, run_id: str) -> list[dict[str, Any]]:
        return self._scored(self._key(run_id, "evals"))

    def progress(self, run_id: str) -> list[dict[str, Any]]:
        return self._scored(self._key(run_id, "progress"))

    def _scored(self, key: str) -> list[dict[str, Any]]:
        with _unavailable(self.description):
            return [json.loads(m) for m in self.client.zrange(key, 0, -1)]

    def delete_run(self, run_id: str) -> None:
        """Remove every key of a run (tests clean up with it)."""
        with _unavailable(self.description):
            keys = [self._key(run_id, p) for p in ("", "summary", "heartbeats", "policy", "evals", "progress")]
            self.client.delete(*keys)
            self.client.zrem(f"{PREFIX}:runs", run_id)

    def close(self) -> None:
        self.client.close()


def _json_values(values: dict[str, Any]) -> dict[str, str]:
    return {k: json.dumps(v, default=float) for k, v in values.items()}
