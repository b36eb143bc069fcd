"""The FMU adapter (registered as ``fmu`` in the entry-point group ``crbridge.adapters``).

Opens FMI 2.0 and 3.0 FMUs, Model Exchange or Co-Simulation, from an ``.fmu`` file or an extracted
folder. The model description is read and the archive extracted once per adapter instance and file;
each :meth:`FMUAdapter.open` instantiates the FMU once for its session. See docs/fmu-adapter.md.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

from crbridge.adapter import Adapter, Capabilities, ReopenSpec
from crbridge.errors import FMUError, ValidationError

__all__ = ["FMUAdapter"]


class FMUAdapter(Adapter):
    """Adapter for Functional Mock-up Units through fmpy.

    The class-level :attr:`capabilities` are the maximum; each session reports what it can really
    do in ``session.capabilities`` (e.g. no ``jacobian`` for Co-Simulation or without directional
    derivatives, ``holdups`` only when the ``holdups`` option maps some).
    """

    name: ClassVar[str] = "fmu"
    version: ClassVar[str] = "0.1.0"
    description: ClassVar[str] = "FMI 2.0 / 3.0 FMUs (Model Exchange and Co-Simulation) through fmpy"
    url: ClassVar[str] = "docs/fmu-adapter.md"
    capabilities: ClassVar[Capabilities] = Capabilities(
        holdups=True, snapshot=True, jacobian=True, dynamic=True, reopen=True
    )
    suffixes: ClassVar[tuple[str, ...]] = (".fmu",)

    def __init__(self) -> None:
        self._models: dict[tuple[str, str, float, str], Any] = {}

    def clear_cache(self) -> None:
        """Forget the FMUs read so far (the next :meth:`open` reads the model description again)."""
        self._models.clear()

    @classmethod
    def can_open(cls, ref: Any) -> bool:
        """An ``.fmu`` path, or a folder holding ``modelDescription.xml`` (an extracted FMU)."""
        if super().can_open(ref):
            return True
        if isinstance(ref, (str, os.PathLike)):
            try:
                return Path(ref).is_dir() and (Path(ref) / "modelDescription.xml").is_file()
            except OSError:
                return False
        return False

    def _load(self, ref: Any, extract_dir: str | None, interface: str) -> Any:
        from .archive import prepare
        from .model import load_model

        if not isinstance(ref, (str, os.PathLike)):
            kind = type(ref).__name__
            msg = f"the fmu adapter opens a path to an .fmu file or an extracted folder, got {kind}"
            raise ValidationError(msg, key="ref", value=repr(ref), expected="path")
        path = Path(ref)
        try:
            mtime = path.stat().st_mtime
        except OSError:
            mtime = -1.0
        key = (str(path.resolve()), str(extract_dir), mtime, interface)
        model = self._models.get(key)
        if model is None:
            folder = prepare(path, extract_dir)
            model = load_model(folder, interface)
            self._models[key] = model
        return model

    def open(self, ref: Any, **options: Any) -> Any:
        """Open an FMU and return an :class:`~crbridge_fmu.session.FMUSession`.

        Parameters
        ----------
        ref
            Path of an ``.fmu`` file or of an extracted FMU folder.
        **options
            See :class:`~crbridge_fmu.options.FMUOptions` (``interface``, ``holdups``,
            ``start_values``, tolerances, ...).

        Raises
        ------
        FMUError
            Unusable file (not a ZIP, no modelDescription.xml, unsupported FMI version, no binary
            for this platform, unsafe archive entries) or a failing FMI call.
        ValidationError
            An unknown or invalid option.
        """
        from .options import parse_options
        from .session import FMUSession

        opts = parse_options(options)
        model = self._load(ref, opts.extract_dir, opts.interface)
        interface = opts.interface
        if interface == "auto":
            interface = "me" if "me" in model.interfaces else "cs"
        if interface not in model.interfaces:
            have = ", ".join({"me": "Model Exchange", "cs": "Co-Simulation"}[k] for k in model.interfaces)
            want = {"me": "Model Exchange", "cs": "Co-Simulation"}[interface]
            msg = f"FMU {model.folder.source} has no {want} interface (it has {have})"
            raise FMUError(msg, adapter="fmu", file=model.folder.source, key=interface)
        from .archive import binary_path

        binary_path(model.folder, str(model.interfaces[interface]["modelIdentifier"]))
        return FMUSession(self, model, opts, interface)

    def reopen(self, spec: ReopenSpec) -> Any:
        """Open a session from a :class:`~crbridge.adapter.ReopenSpec` (values set, state restored)."""
        session = self.open(spec.ref, **dict(spec.options))
        if spec.values:
            session.set_values(dict(spec.values))
        if spec.state is not None:
            session.restore(spec.state)
        return session
