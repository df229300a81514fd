"""One policy file from several: ``python -m uav_torchrl.pipeline.ensemble --out OUT.pt A.pt B.pt ...``.

The file is a policy file like a run's ``policy.pt`` (the same format, envelope and digest),
whose actor is a :class:`~uav_torchrl.modules.PolicyEnsemble` of the members: every
consumer of :func:`~uav_torchrl.pipeline.export.load_policy` (the evaluation harness, the
recipe's flights, the re-flight) flies it as one policy. The members
must share the algorithm, the network and the world they learnt in (so their observations and
actions mean the same), e.g. the seeds of one recipe; DQN's categorical actions have no
median and are refused. The file records each member's path and the SHA-256 of its bytes.

An ensemble has no critic file, so the evaluation harness leaves its attacked rows out (with
a warning, as for any agent without a critic).
"""
from __future__ import annotations

import argparse
import hashlib
import os
from pathlib import Path
from typing import Sequence

from uav_torchrl.modules.policy_ensemble import ENSEMBLE_COMBINES, PolicyEnsemble
from uav_torchrl.pipeline.export import POLICY_FORMAT, POLICY_KIND, load_policy, read_policy_file
from uav_torchrl.pipeline.safe_files import FileError, save_file
from uav_torchrl.pipeline.schema import Algorithm

__all__ = ["export_ensemble", "main"]

_SHARED = ("algorithm", "network", "world")


def _first_difference(a, b, prefix: str) -> tuple[str, object, object]:
    """The first key (dotted) where two recorded settings differ, and its two values."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                return _first_difference(a.get(key), b.get(key), f"{prefix}.{key}")
    return prefix, a, b


def export_ensemble(path: str | os.PathLike, members: Sequence[str | os.PathLike],
                    combine: str = "median") -> Path:
    """Write the policies ``members`` as one :class:`~uav_torchrl.modules.PolicyEnsemble` to
    ``path`` (atomic; nothing is written when a check fails) and return the path.

    Raises ``ValueError`` naming the bad value: fewer than two members, an unknown
    ``combine``, ``path`` among the members, a member that is itself an ensemble or a DQN
    policy, members whose algorithm, network or world differ (the first differing key);
    :class:`~uav_torchrl.pipeline.safe_files.FileError` for a damaged or foreign file.
    """
    path, members = Path(path), [Path(m) for m in members]
    if combine not in ENSEMBLE_COMBINES:
        raise ValueError(f"combine={combine!r}: expected one of {list(ENSEMBLE_COMBINES)}")
    if len(members) < 2:
        raise ValueError(f"an ensemble needs at least 2 member policies, got {len(members)}")
    if any(path.resolve() == m.resolve() for m in members):
        raise ValueError(f"--out {path} is one of the members: it would be overwritten")
    payloads = [read_policy_file(m) for m in members]
    for member, payload in zip(members, payloads):
        if "ensemble" in payload:
            raise ValueError(f"{member}: already an ensemble of {payload['ensemble']['members']} "
                             f"policies; list its members instead")
        if Algorithm(payload["algorithm"]) is Algorithm.dqn:
            raise ValueError(f"{member}: a dqn policy; its categorical actions have no median or mean")
        for part in _SHARED:
            if payload[part] != payloads[0][part]:
                key, mine, theirs = _first_difference(payload[part], payloads[0][part], part)
                raise ValueError(f"{member}: {key}={mine!r} but {members[0]} has {theirs!r}; the "
                                 f"members of an ensemble share one algorithm, network and world")
    ensemble = PolicyEnsemble([load_policy(m, world="learning")[0] for m in members], combine)
    sources = [{"file": str(m), "sha256": hashlib.sha256(m.read_bytes()).hexdigest()} for m in members]
    payload = {"format": POLICY_FORMAT, **{part: payloads[0][part] for part in _SHARED},
               "state_dict": ensemble.state_dict(),
               "ensemble": {"combine": combine, "members": len(members), "sources": sources}}
    return save_file(path, payload, kind=POLICY_KIND)


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(prog="python -m uav_torchrl.pipeline.ensemble",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("members", nargs="+", type=Path, metavar="POLICY",
                    help="policy files (a run's policy.pt, seed<k>.pt) of one algorithm, network and world")
    ap.add_argument("--out", type=Path, required=True, help="the ensemble's policy file")
    ap.add_argument("--combine", default="median", choices=ENSEMBLE_COMBINES,
                    help="how the members' actions become one (default: median)")
    args = ap.parse_args(argv)
    try:
        path = export_ensemble(args.out, args.members, args.combine)
    except (FileError, FileNotFoundError, ValueError) as err:
        raise SystemExit(f"error: {err}") from None
    print(f"{path}: {len(args.members)} policies, {args.combine}, {path.stat().st_size / 1024:.0f} kB")
    return path


if __name__ == "__main__":
    main()
