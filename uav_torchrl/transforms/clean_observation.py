"""Clean and attacked observations side by side: the key each clean copy is kept under, and
:func:`restore_clean_observation`, which puts the clean ones back before the replay stores them
(Algorithm 4 acts on the attacked state but stores the clean transition)."""
from __future__ import annotations

from collections.abc import Sequence

from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key

__all__ = ["default_clean_key", "restore_clean_observation"]


def _clean_keys_for(in_keys: list, clean_keys) -> list:
    """``clean_keys`` as a key list (default: :func:`default_clean_key` of each in key)."""
    clean_keys = ([default_clean_key(k) for k in in_keys] if clean_keys is None
                  else _as_key_list(clean_keys))
    if len(clean_keys) != len(in_keys):
        raise ValueError(
            f"clean_keys must match in_keys one to one, got {clean_keys} for {in_keys}")
    return clean_keys


def default_clean_key(key: NestedKey) -> NestedKey:
    """``"observation" -> "observation_clean"``; ``("a", "b") -> ("a", "b_clean")``."""
    if isinstance(key, str):
        return f"{key}_clean"
    key = tuple(key)
    return (*key[:-1], f"{key[-1]}_clean")


def _as_key_list(keys: NestedKey | Sequence[NestedKey]) -> list[NestedKey]:
    # TorchRL convention: a str or a tuple is ONE (possibly nested) key; a list holds keys
    if isinstance(keys, (str, tuple)):
        return [unravel_key(keys)]
    return [unravel_key(k) for k in keys]


def _join(prefix: tuple[str, ...], key: NestedKey) -> NestedKey:
    return unravel_key((*prefix, key)) if prefix else key


def restore_clean_observation(
    tensordict: TensorDictBase,
    in_keys: Sequence[NestedKey] = ("observation",),
    clean_keys: Sequence[NestedKey] | None = None,
    *,
    perturbed_keys: Sequence[NestedKey] | None = None,
    drop_clean: bool = True,
) -> TensorDictBase:
    """Put the clean observations back in place before the data goes to a replay buffer.

    Algorithm 4 acts on the attacked state ``s'_t`` but stores the clean transition
    ``(s_t, a_t, r_t, s_{t+1})``.  This swaps ``clean_keys`` into ``in_keys`` both at the
    root (``s_t``) and under ``"next"`` (``s_{t+1}``); the action is left as it is (it was
    computed from ``s'_t``).  Works on any batch shape (``[B]``, ``[B, T]``, ...).

    Args:
        tensordict: collected data holding the attacked observations under ``in_keys``.
        in_keys: observation keys the attack wrote to.
        clean_keys: where the clean copies are (default: ``default_clean_key`` of each).
        perturbed_keys: if given, the attacked observations are kept under these keys.
        drop_clean: remove ``clean_keys`` from the result (they would duplicate ``in_keys``).

    Returns:
        A shallow copy of ``tensordict`` (the input is not modified: a collector may hand out
        the same preallocated tensordict at every batch).
    """
    in_keys = _as_key_list(in_keys)
    clean_keys = _clean_keys_for(in_keys, clean_keys)
    if perturbed_keys is not None:
        perturbed_keys = _as_key_list(perturbed_keys)
        if len(perturbed_keys) != len(in_keys):
            raise ValueError(
                f"perturbed_keys must match in_keys, got {perturbed_keys} for {in_keys}"
            )
    out = tensordict.copy()
    dropped = []
    prefixes: list[tuple[str, ...]] = [()]
    if "next" in out.keys():
        prefixes.append(("next",))
    for prefix in prefixes:
        for i, (key, ckey) in enumerate(zip(in_keys, clean_keys)):
            full_key = _join(prefix, key)
            full_ckey = _join(prefix, ckey)
            clean = out.get(full_ckey, None)
            if clean is None:
                raise KeyError(
                    f"clean observation {full_ckey} not found; was the data collected "
                    "with AdversarialObservation on the env?"
                )
            if perturbed_keys is not None:
                out.set(_join(prefix, perturbed_keys[i]), out.get(full_key))
            out.set(full_key, clean)
            dropped.append(full_ckey)
    if drop_clean:
        for key in dropped:  # from the copy: one shallow copy in all, not one per key
            del out[key]
    return out
