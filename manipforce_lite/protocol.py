"""Pre-registration: what a grid will report, fixed before its first report trial runs.

A protocol file (``data/results/<profile>/protocol.json``, committed) holds the grid's whole
spec (recipe, sizes, the report seed block), the primary contrasts, the statistical test and
the smallest effect that counts. :class:`~manipforce_lite.grid.Grid` refuses to run a report
trial when the file is missing or differs from the spec it is about to run, and names the
fields that differ, so a design cannot quietly change after its results were seen.

A protocol is ``registered`` ``"before"`` (the normal case) or ``"after the fact"``: an archive
of results whose seeds were seen before the design was final (:data:`~manipforce_lite.config.RETIRED_SEEDS`),
kept to be read, not believed. Only the latter may hold retired seeds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from .files import write_json_atomic

__all__ = ["Protocol", "ProtocolError", "primary_contrasts", "spec_dict", "spec_sha256", "REGISTRATIONS"]

SCHEMA_VERSION = 1
REGISTRATIONS = ("before", "after the fact")
TEST = ("exact McNemar, two-sided, on the same report seeds; with several training seeds stratified by training "
        "seed (the discordant pairs of every seed summed, exact conditional), each seed's count reported beside")


class ProtocolError(ValueError):
    """A grid and its protocol file disagree (or there is none)."""


def spec_dict(spec) -> dict:
    """A :class:`~manipforce_lite.grid.GridSpec` (or any dataclass of settings, e.g. a RolloutSpec)
    as JSON holds it (nested dataclasses as dicts, tuples as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(spec)))


def spec_sha256(spec) -> str:
    """The sha256 of a spec's canonical JSON (sorted keys, no spaces)."""
    return _json_sha256(spec_dict(spec))


def _json_sha256(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def primary_contrasts(spec) -> list[dict]:
    """The contrasts a grid is run to test, each ``{"task", "method", "against"}`` (variant
    names): per task, RGB-only, the blind script and ``rgb_proprio`` against FMT; on the
    ablation and rate tasks each ablation and rate against FMT."""
    out = []
    for task in spec.tasks:
        variants = ["rgb_only", "blind", "rgb_proprio"]
        variants += list(spec.ablations) if task in spec.ablation_tasks else []
        variants += [r for r in spec.rates if r not in variants] if task in spec.rate_tasks else []
        out += [{"task": task, "method": v, "against": "fmt"} for v in variants]
    return out


def _differences(a, b, path: str = "") -> list[str]:
    """Dotted paths where two JSON values differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            out += _differences(a.get(key, "<absent>"), b.get(key, "<absent>"), f"{path}.{key}" if path else key)
        return out
    return [] if a == b else [f"{path}: protocol {a!r}, grid {b!r}"]


@dataclass(frozen=True)
class Protocol:
    """A grid's pre-registration.

    Attributes:
        grid: the spec (:func:`spec_dict`), its report seed block (``report_start``, ``n_trials``) included.
        registered: ``"before"`` any report trial ran, or ``"after the fact"`` (an archive).
        contrasts: the primary contrasts (:func:`primary_contrasts`).
        test: the statistical test.
        min_effect: the smallest difference in success rates that counts (0.2).
        alpha, power: the test's level and the power a contrast should have at ``min_effect``.
        declared_code_changes: code changes between a grid's cells that its tables may pool
            across, each ``{"group", "tasks", "reason"}`` (``group`` a :data:`~manipforce_lite.provenance.CODE_GROUPS`
            name or ``"unrecorded"`` for cells that recorded no code hash; ``tasks``: names or ``["*"]``).
        note: what a reader should know (why an archive is one).
    """

    grid: dict
    registered: str = "before"
    contrasts: list = field(default_factory=list)
    test: str = TEST
    min_effect: float = 0.2
    alpha: float = 0.05
    power: float = 0.8
    declared_code_changes: list = field(default_factory=list)
    note: str = ""

    def __post_init__(self) -> None:
        if self.registered not in REGISTRATIONS:
            raise ProtocolError(f"registered must be one of {REGISTRATIONS}, got {self.registered!r}")
        if not (0 < self.min_effect <= 1 and 0 < self.alpha < 1 and 0 < self.power < 1):
            raise ProtocolError(f"invalid min_effect, alpha or power: {self.min_effect}, {self.alpha}, {self.power}")

    @classmethod
    def for_spec(cls, spec, **fields) -> "Protocol":
        """The protocol of running ``spec``: its contrasts, the kit's test and thresholds."""
        return cls(grid=spec_dict(spec), contrasts=primary_contrasts(spec), **fields)

    def spec(self):
        from .grid import GridSpec

        return GridSpec.from_dict(self.grid)

    def to_dict(self) -> dict:
        spec = self.spec()
        seeds = spec.report_seeds()
        return {"schema": SCHEMA_VERSION, **dataclasses.asdict(self), "grid_sha256": _json_sha256(self.grid),
                "report_seeds": [seeds[0], seeds[-1]]}

    def save(self, path: str | Path) -> Path:
        return write_json_atomic(Path(path), self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> "Protocol":
        """Read a protocol file; ProtocolError naming the file when it is missing, unreadable, or its
        ``grid_sha256`` is not its grid's (edited by hand)."""
        path = Path(path)
        if not path.exists():
            raise ProtocolError(f"{path}: no protocol file; a grid's report trials run only under a committed "
                                f"protocol (manipforce-lite grid --register writes it from the spec)")
        try:
            raw = json.loads(path.read_text())
            names = {f.name for f in dataclasses.fields(cls)}
            protocol = cls(**{k: v for k, v in raw.items() if k in names})
            protocol.spec()  # a grid the kit can run
            # The grid as written (a spec field added since takes its default, outside the hash).
            digest = _json_sha256(protocol.grid)
        except (json.JSONDecodeError, TypeError, KeyError, ValueError) as error:
            raise ProtocolError(f"{path}: unreadable protocol ({error})") from None
        if raw.get("grid_sha256") != digest:
            raise ProtocolError(f"{path}: grid_sha256 {raw.get('grid_sha256')} is not its grid's ({digest}): "
                                f"the file was edited; write it again from the spec")
        return protocol

    def check(self, spec, source: str | Path = "protocol") -> None:
        """ProtocolError naming ``source`` and every field that differs, unless ``spec`` is the
        protocol's grid, or one task's cells of it at its sizes (:meth:`GridSpec.for_task`: the
        notebooks' grid, which runs chapter 08 on any task with the registered recipe), and
        unless the report seeds are retired ones and the protocol an archive's, registered
        after the fact."""
        if spec.retired and self.registered != "after the fact":
            raise ProtocolError(f"{source}: report seeds {spec.report_start}.. are retired; only an archive "
                                f"registered 'after the fact' may run on them")
        registered = self.spec()
        if spec_sha256(spec) == spec_sha256(registered):
            return
        if len(spec.tasks) == 1 and spec_sha256(spec) == spec_sha256(registered.for_task(spec.tasks[0])):
            return
        against = registered.for_task(spec.tasks[0]) if len(spec.tasks) == 1 else registered
        diff = _differences(spec_dict(against), spec_dict(spec))
        raise ProtocolError(f"{source}: the grid differs from its protocol in " + "; ".join(diff[:8])
                            + (f" (and {len(diff) - 8} more)" if len(diff) > 8 else "")
                            + ": register the new design (a new protocol, committed) before its report trials")

    def declares(self, group: str, task: str) -> bool:
        """Whether the protocol lets a table pool cells of ``task`` whose code ``group`` differs."""
        return any(c.get("group") == group and ("*" in c.get("tasks", []) or task in c.get("tasks", []))
                   for c in self.declared_code_changes)
