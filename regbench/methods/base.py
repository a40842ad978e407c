"""The method interface: ``register(source, target) -> Estimate``."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..config import NoOptions
from ..core import Estimate

NoConfig = NoOptions  # the name a method's plugin knows it by


class Method:
    """Base class of every registration method.

    Subclasses set ``name`` (the registry name, e.g. ``"icp-p2l"``), a one-line ``description`` and ``Config``
    (a dataclass whose fields have defaults; ``-o key=value`` overrides them and every run records them), and
    implement :meth:`register`.

    The harness passes the source and target as float32 (N, 3) arrays, validated (non-empty, finite). A method
    always starts from the identity: where a split supplies an initial guess the harness moves the source by it
    beforehand and composes the result, so methods never see ``T_init``.

    ``threads`` is the number of CPU threads the method may use (``regbench run --threads``).
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    Config: ClassVar[type] = NoConfig
    #: Modules :meth:`warm_up` imports, so that no pair's timing pays for a library's import.
    libraries: ClassVar[tuple[str, ...]] = ()
    #: Config fields naming a file whose content decides the results (weights): see :meth:`content_identity`.
    content_fields: ClassVar[tuple[str, ...]] = ("checkpoint",)

    def __init__(self, config: Any | None = None, threads: int = 1):
        self.config = config if config is not None else self.Config()
        self.threads = max(1, int(threads))

    def warm_up(self) -> None:
        """Once per worker, before the first pair and outside every timing: import libraries, load weights."""
        import importlib

        for module in self.libraries:
            importlib.import_module(module)

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        """Return the transform mapping ``source`` (N, 3) into the frame of ``target`` (M, 3)."""
        raise NotImplementedError

    # The compute table times a pair's preprocessing and its forward pass apart (the paper's figure is the
    # forward pass). A method with per-pair preprocessing (a learned method's voxel pyramid) overrides both.

    def prepare(self, source: np.ndarray, target: np.ndarray) -> Any:
        """Per-pair preprocessing, timed apart from the forward pass; it must not depend on earlier pairs (no
        cache across pairs), so that its time and the forward time are the pair's own. Default: none."""
        return None

    def register_prepared(self, source: np.ndarray, target: np.ndarray, prepared: Any) -> Estimate:
        """The forward pass on :meth:`prepare`'s output. Default: :meth:`register`."""
        return self.register(source, target)

    def model_facts(self) -> dict[str, Any]:
        """Facts of a learned method's model for the compute table: ``parameters`` (count) and
        ``checkpoint_mb`` (size of the weights file). Called after :meth:`warm_up`. Default: none."""
        return {}

    def content_identity(self) -> dict[str, str]:
        """``{field: sha256}`` of each file a :attr:`content_fields` config field names: part of the run
        identity, so that other weights behind the same path are another run (and a resume over them is
        refused), not a second model mixed into this one."""
        from ..files import file_digest

        out = {}
        for name in self.content_fields:
            value = getattr(self.config, name, None)
            if isinstance(value, str) and value:
                digest = file_digest(value)
                if digest is not None:
                    out[name] = digest
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config!r})"


class Identity(Method):
    """The do-nothing baseline: how wrong is the initial guess? Also handy for testing the harness."""

    name = "identity"
    description = "No registration: returns the initial guess (the identity). A floor for every table."

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        return Estimate(np.eye(4), {})
