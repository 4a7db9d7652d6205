"""N envs in subprocess workers: `EnvPool`, the small pool ``--num-envs`` runs on.

Each worker builds one env with ``make_env(i)`` and serves commands over a
pipe: reset, step, a method call, or a picklable function applied to its env.
There is no autoreset: the caller resets an env when it wants (exploration and
DSRL run their envs in episode rounds), and every command can address a subset
of the envs, so an env whose episode ended early stays idle.

Why not ``gymnasium.vector.AsyncVectorEnv``: it autoresets, steps all envs at
once, and its ``call`` takes one argument list for every env; the loops here
need per-env subsets, per-env arguments (a DSRL action chunk for each env) and
resets under the caller's control.

Workers start with the ``forkserver`` method by default (``spawn`` also works),
never ``fork``: a forked copy of a parent that has initialised torch threads or
an EGL context can deadlock. A worker ignores SIGINT (the parent decides when
to stop), exits when its pipe closes, and so never outlives the parent; a
worker that raises is reported as ``RuntimeError("env worker i failed: ...")``
(a ``UserError`` stays a ``UserError``, so the CLI still prints one sentence),
and a worker that dies is reported as such instead of hanging the caller.

A worker whose last command came quickly waits for the next one by polling
its pipe for up to ``spin`` seconds (yielding the CPU between polls) before it
blocks: in lockstep stepping the parent answers within a millisecond, and on
this project's 2-core VMs a worker that blocked in between lost that much again
waking up (random actions on explore/single, N = 2: 1.31x -> 1.87x N = 1 in
``benchmarks/vector_throughput.py --spins 0,0.005``).
A worker whose last wait outlasted ``spin`` (the parent was busy, e.g. with
learner updates) blocks at once, so it never takes CPU from the parent's work.

This module never imports ``tasks``; callers pass the env factory in.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import signal
import time
import traceback
import weakref
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

from tacex_dsrl.errors import UserError

CONTEXTS = ("forkserver", "spawn")
SPIN_S = 0.005  # default longest poll before a worker blocks (see the module docstring)
_CLOSE_TIMEOUT = 5.0  # seconds a worker gets to close its env before it is terminated


def _resolve(env: Any, name: str) -> Any:
    """``env.name``, looking through gymnasium wrappers (which do not forward attributes) to the unwrapped env."""
    if hasattr(env, name):
        return getattr(env, name)
    if hasattr(env, "get_wrapper_attr"):
        return env.get_wrapper_attr(name)
    return getattr(env.unwrapped, name)


def _handle(env: Any, command: str, payload: Any) -> Any:
    if command == "reset":
        seed, options = payload
        return env.reset(seed=seed) if options is None else env.reset(seed=seed, options=options)
    if command == "step":
        return env.step(payload)
    if command == "call":
        name, args = payload
        return _resolve(env, name)(*args)
    if command == "apply":
        fn, args = payload
        return fn(env, *args)
    raise ValueError(f"unknown env worker command {command!r}")


def _failure(err: BaseException) -> tuple[str, str, str]:
    return type(err).__name__, str(err) or type(err).__name__, traceback.format_exc()


def _await_command(conn: Connection, spin: float) -> None:
    """Polls ``conn`` for up to ``spin`` seconds, yielding the CPU between polls; returns early when it is ready."""
    end = time.perf_counter() + spin
    while not conn.poll(0) and time.perf_counter() < end:
        os.sched_yield()


def _worker(index: int, make_env: Callable[[int], Any], conn: Connection, spin: float = 0.0) -> None:
    """Builds env ``index`` and serves the parent's commands until "close" or the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    env = None
    waited = 0.0  # seconds the last command took to come
    try:
        try:
            env = make_env(index)
            conn.send(("ok", (env.observation_space, env.action_space)))
        except Exception as err:
            conn.send(("error", _failure(err)))
            return
        while True:
            try:
                start = time.perf_counter()
                if waited < spin:
                    _await_command(conn, spin)
                command, payload = conn.recv()
                waited = time.perf_counter() - start
            except (EOFError, OSError):  # the parent is gone
                return
            if command == "close":
                env.close()
                env = None
                conn.send(("ok", None))
                return
            try:
                conn.send(("ok", _handle(env, command, payload)))
            except Exception as err:
                conn.send(("error", _failure(err)))
    except (BrokenPipeError, EOFError, OSError):
        return
    finally:
        if env is not None:
            env.close()
        conn.close()


def _shutdown(conns: list[Connection], procs: list[Any]) -> None:
    """Asks every live worker to close its env, then joins (or terminates) them; safe to call twice."""
    for conn, proc in zip(conns, procs):
        if proc.is_alive():
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
    for conn, proc in zip(conns, procs):
        proc.join(_CLOSE_TIMEOUT)
        if proc.is_alive():
            proc.terminate()
            proc.join(1.0)
        conn.close()


class EnvPool:
    """N envs, each built and stepped in its own subprocess worker.

    Args:
        make_env: ``make_env(i)`` builds env i inside worker i; it must be picklable (a module-level
            function or a ``functools.partial`` of one).
        n: Number of envs (workers).
        context: Multiprocessing start method, ``"forkserver"`` (default) or ``"spawn"``.
        timeout: Seconds to wait for a worker's answer before raising (None: wait as long as it lives).
        spin: Longest poll of a worker for its next command before it blocks, seconds (0: always block).

    Attributes:
        n: Number of envs.
        observation_space: Env 0's, fetched once at start.
        action_space: Env 0's.

    Raises:
        UserError: ``n < 1`` or an unknown start method.
        TypeError: ``make_env`` does not pickle.
        RuntimeError: A worker failed to build its env or died while starting.
    """

    def __init__(
        self,
        make_env: Callable[[int], Any],
        n: int,
        *,
        context: str = "forkserver",
        timeout: float | None = None,
        spin: float = SPIN_S,
    ) -> None:
        if not isinstance(n, int) or n < 1:
            raise UserError(f"the number of envs must be an integer >= 1, got {n!r}")
        if not spin >= 0:
            raise UserError(f"the workers' spin must be >= 0 seconds, got {spin!r}")
        if context not in CONTEXTS:
            raise UserError(f"unknown multiprocessing start method {context!r}; accepted: {', '.join(CONTEXTS)}")
        try:
            pickle.dumps(make_env)
        except (pickle.PicklingError, AttributeError, TypeError) as err:
            raise TypeError(
                f"make_env {make_env!r} cannot be sent to a worker process ({err}); pass a module-level "
                "function or a functools.partial of one"
            ) from None
        ctx: Any = mp.get_context(context)  # typeshed's BaseContext lacks Process
        self.n, self.timeout = n, timeout
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        self._pending: tuple[str, list[int]] | None = None
        self._dead: dict[int, str] = {}
        self._finalizer = weakref.finalize(self, _shutdown, self._conns, self._procs)
        try:
            for i in range(n):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_worker, args=(i, make_env, child, spin), daemon=True, name=f"env-worker-{i}")
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            spaces = self._gather(list(range(n)))
        except BaseException:
            self.close()
            raise
        self.observation_space, self.action_space = spaces[0]

    # -- commands ---------------------------------------------------------------------------

    def reset(
        self, seeds: Sequence[int | None], options: dict | None = None, indices: Sequence[int] | None = None
    ) -> list[tuple[dict, dict]]:
        """Resets the envs of ``indices`` (default all), env ``indices[k]`` with ``seeds[k]``.

        Args:
            seeds: One seed (or None: the env's own generator goes on) per index.
            options: Reset options, the same for every env (None: none passed).
            indices: Which envs (None: 0..n-1).

        Returns:
            (obs, info) per index, in the order of ``indices``.
        """
        idx = self._indices(indices)
        if len(seeds) != len(idx):
            raise ValueError(f"reset got {len(seeds)} seeds for {len(idx)} envs")
        self._send("reset", idx, [(seed, options) for seed in seeds])
        return self._finish()

    def step_async(self, actions: Sequence[Any], indices: Sequence[int] | None = None) -> None:
        """Starts one step of each env of ``indices`` with ``actions[k]``; `step_wait` collects them.

        Args:
            actions: One action per index.
            indices: Which envs (None: 0..n-1).
        """
        idx = self._indices(indices)
        if len(actions) != len(idx):
            raise ValueError(f"step_async got {len(actions)} actions for {len(idx)} envs")
        self._send("step", idx, list(actions))

    def step_wait(self) -> list[tuple[Any, float, bool, bool, dict]]:
        """(obs, reward, terminated, truncated, info) of the started step, in the order of its indices."""
        return self._finish("step")

    def step(self, actions: Sequence[Any], indices: Sequence[int] | None = None) -> list[tuple]:
        """`step_async` then `step_wait`."""
        self.step_async(actions, indices)
        return self.step_wait()

    def call_async(self, name: str, args: Sequence[tuple] | None = None, indices: Sequence[int] | None = None) -> None:
        """Starts ``getattr(env, name)(*args[k])`` in each env of ``indices``; `call_wait` collects the results.

        Gymnasium wrappers are looked through: a method only the unwrapped env has is found there.

        Args:
            name: Method name.
            args: One argument tuple per index (None: no arguments).
            indices: Which envs (None: 0..n-1).
        """
        idx = self._indices(indices)
        args = [()] * len(idx) if args is None else list(args)
        if len(args) != len(idx):
            raise ValueError(f"call_async({name!r}) got {len(args)} argument tuples for {len(idx)} envs")
        self._send("call", idx, [(name, tuple(a)) for a in args])

    def call_wait(self) -> list[Any]:
        """The results of the started call, in the order of its indices."""
        return self._finish("call")

    def call(self, name: str, args: Sequence[tuple] | None = None, indices: Sequence[int] | None = None) -> list[Any]:
        """`call_async` then `call_wait`."""
        self.call_async(name, args, indices)
        return self.call_wait()

    def apply(
        self, fn: Callable[..., Any], args: Sequence[tuple] | None = None, indices: Sequence[int] | None = None
    ) -> list[Any]:
        """``fn(env, *args[k])`` in each env's worker (``fn`` picklable): reads or sets what no env method offers.

        Args:
            fn: A module-level function of the env (and the arguments).
            args: One argument tuple per index (None: no arguments).
            indices: Which envs (None: 0..n-1).
        """
        idx = self._indices(indices)
        args = [()] * len(idx) if args is None else list(args)
        self._send("apply", idx, [(fn, tuple(a)) for a in args])
        return self._finish()

    def close(self) -> None:
        """Closes every env and ends the workers; idempotent (also run by ``with`` and at interpreter exit)."""
        self._pending = None
        self._finalizer()

    @property
    def closed(self) -> bool:
        """Whether `close` ran."""
        return not self._finalizer.alive

    def __enter__(self) -> EnvPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return self.n

    # -- plumbing ---------------------------------------------------------------------------

    def _indices(self, indices: Sequence[int] | None) -> list[int]:
        if self.closed:
            raise RuntimeError("the env pool is closed")
        if self._pending is not None:
            raise RuntimeError(f"the env pool still waits for a {self._pending[0]}: call {self._pending[0]}_wait first")
        idx = list(range(self.n)) if indices is None else [int(i) for i in indices]
        bad = [i for i in idx if not 0 <= i < self.n]
        if bad or len(set(idx)) != len(idx):
            raise ValueError(f"env indices must be distinct and in 0..{self.n - 1}, got {list(indices or [])}")
        return idx

    def _send(self, command: str, idx: list[int], payloads: list[Any]) -> None:
        for i in idx:
            if i in self._dead:
                raise RuntimeError(self._dead[i])
        sent: list[int] = []
        for i, payload in zip(idx, payloads):
            try:
                self._conns[i].send((command, payload))
            except (BrokenPipeError, OSError):
                self._dead[i] = self._death(i)
                self._gather(sent)  # keep the pipes in step before raising
                raise RuntimeError(self._dead[i]) from None
            sent.append(i)
        self._pending = (command, idx)

    def _finish(self, command: str | None = None) -> list[Any]:
        if self._pending is None or (command is not None and self._pending[0] != command):
            raise RuntimeError(f"no {command or 'command'} is under way: call the matching _async method first")
        idx = self._pending[1]
        self._pending = None
        return self._gather(idx)

    def _gather(self, idx: list[int]) -> list[Any]:
        """Every answer of ``idx`` (all of them, so the pipes stay in step); then raises the first failure."""
        answers: list[Any] = []
        failure: Exception | None = None
        for i in idx:
            try:
                status, value = self._receive(i)
            except RuntimeError as err:
                failure = failure or err
                answers.append(None)
                continue
            if status == "error" and failure is None:
                kind, message, trace = value
                remote: Exception = (
                    UserError(message) if kind == "UserError" else RuntimeError(f"env worker {i} failed: {message}")
                )
                remote.add_note(f"in env worker {i}:\n{trace}")
                failure = remote
            answers.append(value)
        if failure is not None:
            raise failure
        return answers

    def _receive(self, i: int) -> tuple[str, Any]:
        conn, proc = self._conns[i], self._procs[i]
        if i in self._dead:
            raise RuntimeError(self._dead[i])
        ready = wait([conn, proc.sentinel], timeout=self.timeout)
        if not ready:
            self._dead[i] = f"env worker {i} did not answer within {self.timeout} s"
            raise RuntimeError(self._dead[i])
        if conn.poll():
            try:
                return conn.recv()
            except (EOFError, OSError):
                pass
        self._dead[i] = self._death(i)
        raise RuntimeError(self._dead[i])

    def _death(self, i: int) -> str:
        proc = self._procs[i]
        proc.join(1.0)
        code = proc.exitcode
        how = f"was killed by signal {-code}" if code is not None and code < 0 else f"exited with code {code}"
        return f"env worker {i} died ({how}); the pool cannot continue, close it and start a new one"


MAX_ENVS = 1000  # worker_seed keeps the envs of one run seed apart below this


def worker_seed(seed: int, i: int) -> int:
    """The seed of env ``i`` in an N-env run of seed ``seed``: ``seed * 1000 + i`` (its resets and its sensor noise).

    Args:
        seed: The run's seed.
        i: The env's index, 0 <= i < `MAX_ENVS`.
    """
    if not 0 <= i < MAX_ENVS:
        raise ValueError(f"env index {i} is outside 0..{MAX_ENVS - 1}")
    return seed * MAX_ENVS + i


class EnvView:
    """Env ``i`` of a pool seen as one gymnasium-style env (``reset`` / ``step``), e.g. for evaluation episodes.

    Args:
        pool: The pool.
        i: Which env.
    """

    def __init__(self, pool: EnvPool, i: int) -> None:
        self.pool, self.i = pool, i
        self.observation_space, self.action_space = pool.observation_space, pool.action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        return self.pool.reset([seed], options, indices=[self.i])[0]

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        return self.pool.step([action], indices=[self.i])[0]
