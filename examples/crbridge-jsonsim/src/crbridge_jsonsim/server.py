"""The "simulator": a separate program answering JSON-line requests on stdin/stdout.

It stands for an external simulator (DWSIM, Aspen Plus, an in-house code) that crbridge can only
drive from outside. Run it as ``python server.py CASE_FILE``; it loads the case (a JSON file
``{"model": "pg_cstr", "parameters": {...}}`` naming a crbridge_python model) and then serves one
request per line until ``close`` or end of input.

Protocol (version 1)
--------------------
On start the server writes ``{"hello": "jsonsim", "protocol": 1, "model": "...", "capabilities":
{...}}`` (what the model supports: e.g. no holdups for the blender). Each request
is one JSON object with an ``id`` and a ``cmd``; each reply echoes the ``id``::

    -> {"id": 3, "cmd": "set", "values": {"qw": 5.4}}
    <- {"id": 3, "ok": true, "result": null}
    -> {"id": 4, "cmd": "solve", "timeout": 10}
    <- {"id": 4, "ok": true, "result": {"converged": true, "residual_norm": 1e-15, ...}}
    -> {"id": 5, "cmd": "get", "names": ["T_out", "nope"]}
    <- {"id": 5, "ok": false, "error": {"type": "UnknownVariableError", "message": "...",
                                          "context": {"variable": "nope", "matches": []}}}

Commands: ``variables``, ``set`` (``values``), ``get`` (``names``), ``solve`` (``timeout``),
``holdups``, ``snapshot``, ``restore`` (``snapshot``), ``ping``, ``close``.

The server reuses the model code of ``crbridge_python`` (nothing is copied). Anything the model
prints goes to stderr so that stdout carries only the protocol.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any, TextIO

PROTOCOL = 1


def _jsonable(value: Any) -> Any:
    """Context values as JSON (numbers, strings, lists, dicts; anything else as its repr)."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    try:
        return float(value)
    except (TypeError, ValueError):
        return repr(value)


class Server:
    """Serve one model over a pair of text streams."""

    def __init__(self, case: dict[str, Any], out: TextIO, solve_delay: float = 0.0) -> None:
        from crbridge_python.adapter import PythonAdapter

        self.case = case
        self.out = out
        self.solve_delay = solve_delay
        self.session = PythonAdapter().open(case["model"], parameters=case.get("parameters", {}))

    def send(self, message: dict[str, Any]) -> None:
        self.out.write(json.dumps(message) + "\n")
        self.out.flush()

    # --- commands ----------------------------------------------------------------------------
    def cmd_ping(self, req: dict[str, Any]) -> Any:
        return "pong"

    def cmd_variables(self, req: dict[str, Any]) -> Any:
        return [
            {
                "name": v.name,
                "causality": v.causality.value,
                "unit": v.unit,
                "nominal": v.nominal,
                "lower": v.lower if math.isfinite(v.lower) else None,
                "upper": v.upper if math.isfinite(v.upper) else None,
                "description": v.description,
                "tunable": v.tunable,
            }
            for v in self.session.variables()
        ]

    def cmd_set(self, req: dict[str, Any]) -> Any:
        self.session.set_values(req["values"])

    def cmd_get(self, req: dict[str, Any]) -> Any:
        return self.session.get_values(req["names"])

    def cmd_solve(self, req: dict[str, Any]) -> Any:
        if self.solve_delay:
            time.sleep(self.solve_delay)
        info = self.session.solve(timeout=req.get("timeout"))
        return {
            "converged": info.converged,
            "residual_norm": info.residual_norm,
            "iterations": info.iterations,
            "n_evaluations": info.n_evaluations,
            "method": info.method,
            "message": info.message,
            "seconds": info.seconds,
        }

    def cmd_holdups(self, req: dict[str, Any]) -> Any:
        return {name: h.model_dump() for name, h in self.session.holdups().items()}

    def cmd_snapshot(self, req: dict[str, Any]) -> Any:
        snap = self.session.snapshot()
        return {
            "x": snap["x"].tolist(),
            "u": snap["u"].tolist(),
            "parameters": snap["parameters"],
            "converged": snap["converged"],
        }

    def cmd_restore(self, req: dict[str, Any]) -> Any:
        self.session.restore(req["snapshot"])

    # --- loop --------------------------------------------------------------------------------
    def handle(self, line: str) -> bool:
        """Answer one request line; return False when the server should stop."""
        try:
            req = json.loads(line)
            if not isinstance(req, dict) or "cmd" not in req:
                msg = f"a request must be a JSON object with 'cmd', got {line.strip()[:80]!r}"
                raise ValueError(msg)
        except ValueError as exc:
            self.send({"id": None, "ok": False, "error": {"type": "ProtocolError", "message": str(exc)}})
            return True
        rid, cmd = req.get("id"), req["cmd"]
        if cmd == "close":
            self.send({"id": rid, "ok": True, "result": None})
            return False
        handler = getattr(self, f"cmd_{cmd}", None)
        if handler is None:
            err = {"type": "ProtocolError", "message": f"unknown command {cmd!r}"}
            self.send({"id": rid, "ok": False, "error": err})
            return True
        try:
            result = handler(req)
        except Exception as exc:
            context = getattr(exc, "context", {}) or {}
            err = {"type": type(exc).__name__, "message": str(exc), "context": _jsonable(context)}
            self.send({"id": rid, "ok": False, "error": err})
            return True
        self.send({"id": rid, "ok": True, "result": _jsonable(result)})
        return True


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``python server.py CASE_FILE [--solve-delay S]``."""
    parser = argparse.ArgumentParser(description="JSON-lines simulator serving a crbridge_python model")
    parser.add_argument("case", help="case file (JSON: {'model': ..., 'parameters': {...}})")
    parser.add_argument("--solve-delay", type=float, default=0.0, help="extra seconds per solve")
    args = parser.parse_args(argv)
    protocol_out = sys.stdout
    sys.stdout = sys.stderr  # stray prints must not corrupt the protocol
    try:
        with open(args.case, encoding="utf-8") as fh:
            case = json.load(fh)
        server = Server(case, protocol_out, solve_delay=args.solve_delay)
    except Exception as exc:
        print(f"jsonsim: cannot load case {args.case!r}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    caps = server.session.capabilities.as_dict()
    server.send({"hello": "jsonsim", "protocol": PROTOCOL, "model": str(case["model"]), "capabilities": caps})
    for line in sys.stdin:
        if line.strip() and not server.handle(line):
            break
    return 0


if __name__ == "__main__":
    sys.exit(main())
