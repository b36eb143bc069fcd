"""crbridge adapter for the JSON-lines simulator of :mod:`crbridge_jsonsim.server`.

This is the worked example of docs/adapters.md ("Register an adapter for a new simulator"): a
third-party package that drives a simulator running in **another process**. Everything crbridge
needs is here:

1. :class:`JsonSimAdapter` -- the class crbridge finds through the entry point
   ``jsonsim = "crbridge_jsonsim.adapter:JsonSimAdapter"`` (group ``crbridge.adapters``), with
   metadata, declared capabilities and the file suffix it opens (``.jsonsim`` case files);
2. :class:`JsonSimSession` -- one running simulator: variables, set/get, solve, and the declared
   optional capabilities (holdups, snapshot/restore, reopen);
3. :class:`SimulatorProcess` -- the transport: one request line out, one reply line back, with a
   timeout on every call. A dead process becomes :class:`~crbridge.errors.SimulatorCrashedError`
   (with its exit code and the tail of its stderr), a call that takes too long
   :class:`~crbridge.errors.SimulatorTimeoutError` (the process is then stopped), a reply that is
   not valid protocol an :class:`~crbridge.errors.AdapterError`; errors the simulator reports
   (unknown variable, bounds, non-convergence...) become the matching crbridge error.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import pickle
import queue
import subprocess
import sys
import threading
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import crbridge.errors as errors
from crbridge.adapter import (
    Adapter,
    Capabilities,
    Causality,
    ReopenSpec,
    Session,
    SolveInfo,
    Variable,
)
from crbridge.errors import (
    AdapterError,
    SimulatorCrashedError,
    SimulatorTimeoutError,
    ValidationError,
)

__all__ = ["JsonSimAdapter", "JsonSimOptions", "JsonSimSession", "SimulatorProcess", "case_path"]

__version__ = "0.1.0"

SERVER = Path(__file__).with_name("server.py")
CASES = Path(__file__).with_name("cases")
PROTOCOL = 1


def case_path(name: str) -> Path:
    """Path of a bundled case file (``"pg_cstr"``, ``"two_cstr"``, ``"blender"``)."""
    path = CASES / f"{name}.jsonsim"
    if not path.is_file():
        known = sorted(p.stem for p in CASES.glob("*.jsonsim"))
        msg = f"no bundled jsonsim case {name!r}; known cases: {known}"
        raise ValidationError(msg, key="case", value=name, expected=known)
    return path


def _kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _cleanup(proc: subprocess.Popen[str]) -> None:
    """Finalizer of a session that was never closed: stop the process, release its pipes."""
    _kill(proc)
    for stream in (proc.stdin, proc.stdout, proc.stderr):
        if stream is not None:
            with contextlib.suppress(OSError, ValueError):
                stream.close()


def _pump_lines(stream: Any, lines: queue.Queue[str | None]) -> None:
    """Reader thread: every stdout line into the queue, then ``None`` at end of file."""
    with contextlib.suppress(OSError, ValueError):  # pipe closed under us
        for line in stream:
            lines.put(line)
    lines.put(None)


def _pump_tail(stream: Any, tail: collections.deque[str]) -> None:
    """Reader thread: keep the last stderr lines (for crash messages)."""
    with contextlib.suppress(OSError, ValueError):
        for line in stream:
            tail.append(line.rstrip("\n"))


class SimulatorProcess:
    """A simulator program spoken to in JSON lines over its stdin/stdout.

    Parameters
    ----------
    command
        Program and arguments (started with :class:`subprocess.Popen`).
    startup_timeout
        Seconds to wait for the ``hello`` line.
    name
        How to name the simulator in messages.
    """

    def __init__(self, command: Sequence[str], startup_timeout: float = 30.0, name: str = "jsonsim") -> None:
        self.command = list(command)
        self.name = name
        self._id = 0
        self._dead_reason = ""
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            self.proc = subprocess.Popen(
                self.command,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                encoding="utf-8",
                bufsize=1,
                env=env,
            )
        except OSError as exc:
            msg = f"cannot start simulator {self.command!r}: {exc}"
            raise SimulatorCrashedError(msg, adapter=name, command=self.command) from exc
        self._finalizer = weakref.finalize(self, _cleanup, self.proc)
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._stderr: collections.deque[str] = collections.deque(maxlen=40)
        # the pump threads hold the streams, not ``self``: an unclosed session can be collected
        self._threads = [
            threading.Thread(target=_pump_lines, args=(self.proc.stdout, self._lines), daemon=True),
            threading.Thread(target=_pump_tail, args=(self.proc.stderr, self._stderr), daemon=True),
        ]
        for t in self._threads:
            t.start()
        try:
            self.hello = self._handshake(startup_timeout)
        except BaseException:
            self.close()  # never leave a process or pipes behind
            raise

    def _handshake(self, startup_timeout: float) -> dict[str, Any]:
        try:
            hello = self._read(startup_timeout, "startup")
        except AdapterError as exc:
            if isinstance(exc, (SimulatorCrashedError, SimulatorTimeoutError)):
                raise
            msg = f"simulator {self.command!r} did not greet with the jsonsim hello line: {exc.message}"
            raise AdapterError(msg, adapter=self.name, call="startup") from None
        if not isinstance(hello, dict) or hello.get("hello") != "jsonsim":
            msg = f"simulator {self.command!r} did not greet with the jsonsim hello line; got {hello!r}"
            raise AdapterError(msg, adapter=self.name, call="startup")
        if hello.get("protocol") != PROTOCOL:
            msg = f"simulator speaks protocol {hello.get('protocol')!r}; this adapter speaks {PROTOCOL}"
            raise AdapterError(msg, adapter=self.name, call="startup")
        return hello

    @property
    def alive(self) -> bool:
        """Whether the process is running and usable."""
        return not self._dead_reason and self.proc.poll() is None

    def stderr_tail(self) -> str:
        """The last lines the simulator wrote to stderr."""
        return "\n".join(self._stderr)

    def _crashed(self, call: str) -> SimulatorCrashedError:
        try:
            code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            code = None
        for t in self._threads:
            t.join(timeout=1)
        tail = self.stderr_tail()
        self._dead_reason = self._dead_reason or f"exited with code {code}"
        msg = f"simulator process {self.proc.pid} ({self.name}) died during {call!r}: exit code {code}" + (
            f"; last stderr lines:\n{tail}" if tail else ""
        )
        return SimulatorCrashedError(msg, adapter=self.name, call=call, returncode=code, stderr=tail)

    def _read(self, timeout: float, call: str) -> Any:
        try:
            line = self._lines.get(timeout=timeout)
        except queue.Empty:
            self.kill(reason=f"stopped after {call!r} exceeded its timeout of {timeout:g} s")
            msg = (
                f"simulator process {self.proc.pid} ({self.name}) did not answer {call!r} within "
                f"{timeout:g} s; the process was stopped"
            )
            raise SimulatorTimeoutError(msg, adapter=self.name, call=call, timeout=timeout) from None
        if line is None:
            raise self._crashed(call)
        try:
            return json.loads(line)
        except ValueError:
            self.kill(reason="stopped after a protocol error")
            msg = (
                f"protocol error from simulator {self.name} during {call!r}: expected one JSON object "
                f"per line, got {line.strip()[:200]!r}; the process was stopped"
            )
            raise AdapterError(msg, adapter=self.name, call=call, line=line[:200]) from None

    # --- requests --------------------------------------------------------------------------------
    def request(self, cmd: str, wait: float, **args: Any) -> Any:
        """Send one request, wait up to ``wait`` seconds for the reply and return its ``result``.

        Raises the crbridge error the simulator reports, :class:`SimulatorTimeoutError`,
        :class:`SimulatorCrashedError` or :class:`AdapterError` (protocol error).
        """
        if self._dead_reason or self.proc.poll() is not None:
            reason = self._dead_reason or f"exited with code {self.proc.returncode}"
            msg = f"simulator process {self.proc.pid} ({self.name}) is not running ({reason}); cannot {cmd!r}"
            raise SimulatorCrashedError(msg, adapter=self.name, call=cmd, returncode=self.proc.returncode)
        self._id += 1
        rid = self._id
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(json.dumps({"id": rid, "cmd": cmd, **args}) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            raise self._crashed(cmd) from None
        reply = self._read(wait, cmd)
        if not isinstance(reply, dict) or reply.get("id") != rid or "ok" not in reply:
            self.kill(reason="stopped after a protocol error")
            msg = (
                f"protocol error from simulator {self.name}: reply {reply!r} does not answer "
                f"request {rid} ({cmd!r}); the process was stopped"
            )
            raise AdapterError(msg, adapter=self.name, call=cmd)
        if reply["ok"]:
            return reply.get("result")
        raise _error_from_reply(reply.get("error") or {}, self.name, cmd)

    def kill(self, reason: str = "stopped") -> None:
        """Stop the process now."""
        self._dead_reason = self._dead_reason or reason
        _kill(self.proc)

    def close(self, timeout: float = 5.0) -> None:
        """Ask the simulator to exit, stop it if it does not, release the pipes (idempotent)."""
        if self.proc.poll() is None and not self._dead_reason:
            with contextlib.suppress(errors.CrbridgeError):
                self.request("close", timeout)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=timeout)
        self._dead_reason = self._dead_reason or "closed"
        _kill(self.proc)
        for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()
        for t in self._threads:
            t.join(timeout=1)
        self._finalizer.detach()


def _error_from_reply(err: Mapping[str, Any], adapter: str, call: str) -> errors.CrbridgeError:
    """Turn a reported error into the crbridge exception of the same name (else AdapterError)."""
    kind = str(err.get("type", "Error"))
    message = str(err.get("message", "(no message)"))
    context = dict(err.get("context") or {})
    context.update(adapter=adapter, call=call)
    cls = getattr(errors, kind, None)
    if isinstance(cls, type) and issubclass(cls, errors.CrbridgeError):
        return cls(message, **context)
    if kind == "ProtocolError":
        return AdapterError(f"protocol error reported by simulator {adapter}: {message}", **context)
    return AdapterError(f"simulator {adapter} failed in {call!r}: {kind}: {message}", **context)


@dataclass(frozen=True)
class JsonSimOptions:
    """Options of :meth:`JsonSimAdapter.open`.

    Attributes
    ----------
    call_timeout
        Seconds allowed for any request other than solve.
    solve_grace
        Seconds added to a solve's own timeout before the adapter gives up on the process.
    solve_timeout
        Default solve timeout (s) when ``Session.solve`` gets ``None``.
    startup_timeout
        Seconds allowed for the simulator to start.
    solve_delay
        Extra seconds the simulator sleeps per solve (to exercise timeouts).
    command
        Replace the simulator program (list of arguments); default runs ``server.py`` with
        ``sys.executable``.
    """

    call_timeout: float = 30.0
    solve_grace: float = 5.0
    solve_timeout: float = 60.0
    startup_timeout: float = 30.0
    solve_delay: float = 0.0
    command: tuple[str, ...] | None = None

    @classmethod
    def from_kwargs(cls, options: Mapping[str, Any]) -> JsonSimOptions:
        """Validate keyword options (unknown keys and non-positive timeouts are refused)."""
        known = set(cls.__dataclass_fields__)
        for key in options:
            if key not in known:
                matches = errors.close_matches(key, known)
                hint = f"; did you mean {', '.join(map(repr, matches))}?" if matches else ""
                msg = f"unknown jsonsim option {key!r}{hint} (options: {sorted(known)})"
                raise ValidationError(msg, key=key, expected=sorted(known))
        opts = dict(options)
        if opts.get("command") is not None:
            opts["command"] = tuple(str(c) for c in opts["command"])
        out = cls(**opts)
        for key in ("call_timeout", "solve_timeout", "startup_timeout", "solve_grace"):
            value = getattr(out, key)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                msg = f"jsonsim option {key!r} must be a positive number of seconds, got {value!r}"
                raise ValidationError(msg, key=key, value=value, expected="positive seconds")
        return out


_HOLDUP_KINDS = {"column": "ColumnHoldup", "exchanger": "ExchangerHoldup", "vessel": "VesselHoldup"}


class JsonSimSession(Session):
    """One running simulator process (see :class:`JsonSimAdapter`)."""

    time_unit = "min"

    def __init__(self, case: Path, options: JsonSimOptions) -> None:
        self.case = case
        self.options = options
        command = list(options.command) if options.command else [sys.executable, str(SERVER), str(case)]
        if not options.command and options.solve_delay:
            command += ["--solve-delay", str(options.solve_delay)]
        self.sim = SimulatorProcess(command, options.startup_timeout, name="jsonsim")
        self._variables: list[Variable] | None = None
        # narrow the adapter's declared maximum to what this simulator case reports
        reported = self.sim.hello.get("capabilities") or {}
        declared = JsonSimAdapter.capabilities.as_dict()
        self.capabilities = Capabilities(**{k: v and bool(reported.get(k, v)) for k, v in declared.items()})

    @property
    def process(self) -> subprocess.Popen[str]:
        """The simulator's process (for monitoring)."""
        return self.sim.proc

    def _call(self, cmd: str, **args: Any) -> Any:
        return self.sim.request(cmd, self.options.call_timeout, **args)

    # --- required -----------------------------------------------------------------------------
    def variables(self) -> list[Variable]:
        """Variables as the simulator describes them (asked once, then cached)."""
        if self._variables is None:
            rows = self._call("variables")
            self._variables = [
                Variable(
                    name=r["name"],
                    causality=Causality(r["causality"]),
                    unit=r.get("unit", ""),
                    nominal=r.get("nominal"),
                    lower=-math.inf if r.get("lower") is None else float(r["lower"]),
                    upper=math.inf if r.get("upper") is None else float(r["upper"]),
                    description=r.get("description", ""),
                    tunable=bool(r.get("tunable", True)),
                )
                for r in rows
            ]
        return list(self._variables)

    def set_values(self, values: Mapping[str, float]) -> None:
        """Send new input/parameter values (errors such as unknown names come back as crbridge errors)."""
        self._call("set", values={str(k): float(v) for k, v in values.items()})

    def get_values(self, names: Sequence[str]) -> dict[str, float]:
        """Read variables from the simulator."""
        got = self._call("get", names=list(names))
        return {n: float(got[n]) for n in names}

    def solve(self, timeout: float | None = None) -> SolveInfo:
        """Ask the simulator to solve; the pipe wait is ``timeout + solve_grace`` seconds."""
        limit = self.options.solve_timeout if timeout is None else float(timeout)
        result = self.sim.request("solve", limit + self.options.solve_grace, timeout=limit)
        return SolveInfo(**{k: result[k] for k in SolveInfo.__dataclass_fields__ if k in result})

    # --- declared capabilities ----------------------------------------------------------------
    def holdups(self) -> dict[str, Any]:
        """Holdup records reported by the simulator, as :mod:`crbridge.holdups` objects."""
        import crbridge.holdups as holdups

        out: dict[str, Any] = {}
        for name, data in self._call("holdups").items():
            cls = getattr(holdups, _HOLDUP_KINDS.get(str(data.get("kind")), ""), None)
            if cls is None:
                msg = f"simulator reported holdup {name!r} of unknown kind {data.get('kind')!r}"
                raise AdapterError(msg, adapter="jsonsim", call="holdups")
            out[name] = cls(**data)
        return out

    def snapshot(self) -> dict[str, Any]:
        """The simulator's state as plain JSON data (picklable)."""
        return dict(self._call("snapshot"))

    def restore(self, snap: Any) -> None:
        """Send a snapshot back to the simulator."""
        self._call("restore", snapshot=snap)

    def reopen_spec(self) -> ReopenSpec:
        """Case path plus options: a worker starts its own simulator process."""
        opts = {k: getattr(self.options, k) for k in JsonSimOptions.__dataclass_fields__}
        opts = {k: v for k, v in opts.items() if v != JsonSimOptions.__dataclass_fields__[k].default}
        inputs = [v.name for v in self.variables() if v.causality is Causality.INPUT]
        state = pickle.dumps(self.snapshot())  # crbridge.plugins.reopen restores it in the worker
        return ReopenSpec(
            adapter="jsonsim", ref=str(self.case), options=opts, state=state, values=self.get_values(inputs)
        )

    def close(self) -> None:
        """Stop the simulator process (idempotent)."""
        self.sim.close()


class JsonSimAdapter(Adapter):
    """Adapter for simulators that speak the jsonsim JSON-lines protocol (``.jsonsim`` case files)."""

    name: ClassVar[str] = "jsonsim"
    version: ClassVar[str] = __version__
    description: ClassVar[str] = "External simulator driven by JSON lines over stdin/stdout (worked example)"
    url: ClassVar[str] = "docs/adapters.md"
    capabilities: ClassVar[Capabilities] = Capabilities(holdups=True, snapshot=True, reopen=True)
    suffixes: ClassVar[tuple[str, ...]] = (".jsonsim",)
    session_class = JsonSimSession

    def open(self, ref: Any, **options: Any) -> JsonSimSession:
        """Start a simulator process for the case file ``ref``.

        Parameters
        ----------
        ref
            Path of a ``.jsonsim`` case file (JSON: ``{"model": ..., "parameters": {...}}``).
        **options
            Fields of :class:`JsonSimOptions`.
        """
        opts = JsonSimOptions.from_kwargs(options)
        path = Path(os.fspath(ref))
        if not path.is_file():
            msg = f"jsonsim case file {str(path)!r} does not exist"
            raise ValidationError(msg, file=path, key="ref", value=str(path))
        session = JsonSimSession(path, opts)
        session.adapter = self
        return session
