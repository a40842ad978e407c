"""The training protocol: the methods ``regbench train`` can train implement these five methods.

- ``build_model() -> torch.nn.Module``: a freshly (seeded) initialised network, on the CPU.
- ``training_losses(model, source, target, T_gt) -> dict[str, Tensor]``: the loss terms of one pair (float
  (N, 3) arrays, ``target ~ T_gt @ source``), with the total under ``"loss"`` (differentiable).
- ``estimate(model, source, target) -> Estimate``: register with ``model`` (validation; inference mode inside).
- ``checkpoint_state(model) -> dict``: what the method's own loader reads back (tensors, str, numbers, bool,
  lists, dicts only, so that ``torch.load(weights_only=True)`` reads it); the trainer adds its ``"trainer"`` key.
- ``load_state(model, data, origin)``: load such a dict, refusing one made for another configuration.

A trainer checkpoint is therefore also a checkpoint of the method: ``-o checkpoint=runs/.../best.pt`` loads it.
"""

from __future__ import annotations

from ..errors import RegbenchError

TRAINING_PROTOCOL = ("build_model", "training_losses", "estimate", "checkpoint_state", "load_state")


def is_trainable(cls: type) -> bool:
    return all(callable(getattr(cls, name, None)) for name in TRAINING_PROTOCOL)


def require_trainable(name: str, cls: type) -> None:
    """Raise a one-line RegbenchError when method ``name`` cannot be trained."""
    if not is_trainable(cls):
        from ..registry import methods

        learned = []
        for other in methods.names():
            try:
                if is_trainable(methods.get(other)):
                    learned.append(other)
            except Exception:  # noqa: BLE001 - a broken plugin must not hide this message
                continue
        raise RegbenchError(f"method {name!r} is not a learned method and cannot be trained "
                            f"(trainable: {', '.join(learned) or 'none'})")
