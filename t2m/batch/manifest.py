"""The manifest of ``t2m batch``: sequences x settings x prior levels x seeds -> cells.

A manifest (YAML, see docs/batch.md)::

    config: configs/synthetic.yaml         # optional, for every cell (--config)
    set: [mapping.iterations=10]           # optional, for every cell (--set)
    seeds: [0, 1]                          # default [0]; {seed} in a path, the prior noise seed, seed_keys
    seed_keys: [mapping.seed]              # optional: configuration keys set to the seed
    priors: [none]                         # default prior levels of a setting: none | clean | light | heavy
    retries: 2                             # optional: attempts after the first of a crashed / killed cell
    sequences:
      - path: data/seq_a                   # relative paths are relative to the manifest's folder
        name: seq_a                        # default: the folder's name
        prior: data/seq_a/groundtruth.txt  # optional pose prior (clean; light / heavy are perturbed from it)
        gt: data/seq_a                     # optional: `t2m eval --gt` (a folder with groundtruth.txt or a file)
        size: 320x256                      # optional: `t2m run --size`
    settings:                              # default {default: []}
      full: []                             # a list of --set overrides
      no_pose_opt: {set: [mapping.no_pose_opt=true], priors: [light, heavy]}

One cell per (sequence, setting, prior level, seed); its workspace is
``DIR/<sequence>/<setting>[-<prior>]/s<seed>/`` (no suffix for prior ``none``).
Everything that can be checked without the data is checked here, before a cell
starts: names, keys, prior levels, and every cell's configuration (loaded and
validated as ``t2m run`` would). The sequence paths are not: on a cluster they
need only exist where the cells run, and a missing one fails its cells alone.
"""

from __future__ import annotations

import hashlib
import json
import re
import string
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from t2m.config import MAX_IMAGE_SIDE, MIN_IMAGE_SIDE
from t2m.errors import InputError

__all__ = ["PRIOR_LEVELS", "SequenceSpec", "SettingSpec", "Manifest", "Cell", "parse_manifest", "load_manifest",
           "plan_cells", "with_options"]

#: Prior levels: no prior, the prior as given, or perturbed as `t2m perturb --level light|heavy` (seeded).
PRIOR_LEVELS = ("none", "clean", "light", "heavy")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")
_SIZE = re.compile(r"^\d{1,5}x\d{1,5}$")
_TOP_KEYS = {"config", "set", "seeds", "seed_keys", "priors", "retries", "sequences", "settings"}
_SEQ_KEYS = {"path", "name", "prior", "gt", "size"}
_SETTING_KEYS = {"set", "priors"}
MAX_RETRIES = 10


@dataclass(frozen=True)
class SequenceSpec:
    """One sequence of the manifest; paths absolute, possibly with ``{seed}``."""

    name: str
    path: str
    prior: str | None = None
    gt: str | None = None
    size: str | None = None


@dataclass(frozen=True)
class SettingSpec:
    """One named setting: its ``--set`` overrides and the prior levels it runs under."""

    name: str
    overrides: tuple[str, ...]
    priors: tuple[str, ...]


@dataclass(frozen=True)
class Manifest:
    """A parsed, validated manifest."""

    source: str
    sequences: tuple[SequenceSpec, ...]
    settings: tuple[SettingSpec, ...]
    seeds: tuple[int, ...] = (0,)
    config: str | None = None
    overrides: tuple[str, ...] = ()
    seed_keys: tuple[str, ...] = ()
    retries: int | None = None


@dataclass(frozen=True)
class Cell:
    """One ``t2m run`` (+ ``t2m eval``): everything its subprocess needs, paths resolved for its seed."""

    sequence: str
    setting: str  # the setting's name, with -<prior> unless the prior level is none
    seed: int
    data: str
    prior_level: str
    prior_source: str | None  # the clean prior (or the GT) that clean / light / heavy start from
    gt: str | None
    size: str | None
    config: str | None
    overrides: tuple[str, ...]

    @property
    def key(self) -> str:
        """``sequence/setting/s<seed>``, also the workspace's path under the batch folder."""
        return f"{self.sequence}/{self.setting}/s{self.seed}"

    def workspace(self, out: str | Path) -> Path:
        return Path(out) / self.sequence / self.setting / f"s{self.seed}"

    def fingerprint(self) -> str:
        """A hash of everything that decides the cell's result: a changed manifest entry redoes the cell."""
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:16]


def _err(where: str, problem: str) -> InputError:
    return InputError(f"{where}: {problem}")


def _str_list(value: Any, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) and v.strip() for v in value):
        raise _err(where, f"expected a list of strings, got {value!r}")
    return tuple(v.strip() for v in value)


def _placeholders_ok(value: str) -> bool:
    """Every ``{...}`` of ``value`` is ``{seed}`` itself (``{{`` / ``}}`` are braces): one folder per seed."""
    try:
        fields = [(name, spec, conv) for _, name, spec, conv in string.Formatter().parse(value) if name is not None]
    except ValueError:  # an unmatched brace
        return False
    return all(f == ("seed", "", None) for f in fields)


def _path(value: Any, base: Path, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _err(where, f"expected a non-empty path, got {value!r}")
    if not _placeholders_ok(value):
        raise _err(where, f"{value!r}: the only placeholder a path may hold is {{seed}} (no index, attribute or "
                          "format: each seed must get its own path)")
    p = Path(value.strip()).expanduser()
    return str(p if p.is_absolute() else (base / p).absolute())


def _name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not _NAME.match(value):
        raise _err(where, f"{value!r}: a name is letters, digits and . _ + - (it names a folder)")
    return value


def _priors(value: Any, where: str) -> tuple[str, ...]:
    levels = _str_list(value, where)
    bad = [v for v in levels if v not in PRIOR_LEVELS]
    if bad or not levels:
        raise _err(where, f"prior levels must be a non-empty list of {', '.join(PRIOR_LEVELS)}, got {value!r}")
    return tuple(dict.fromkeys(levels))


def _unknown(data: dict, allowed: set[str], where: str) -> None:
    extra = sorted(set(map(str, data)) - allowed)
    if extra:
        raise _err(where, f"unknown key(s) {', '.join(extra)} (allowed: {', '.join(sorted(allowed))})")


def _sequence(item: Any, base: Path, where: str) -> SequenceSpec:
    if isinstance(item, str):
        item = {"path": item}
    if not isinstance(item, dict):
        raise _err(where, f"expected a path or a mapping with `path:`, got {item!r}")
    _unknown(item, _SEQ_KEYS, where)
    if "path" not in item:
        raise _err(where, "missing `path:`")
    path = _path(item["path"], base, f"{where}.path")
    if "name" in item:
        name = _name(item["name"], f"{where}.name")
    elif "{seed}" in path:
        raise _err(where, "a path with {seed} needs a `name:`")
    else:
        name = _name(Path(path).name, f"{where}.path (its folder name; give a `name:`)")
    size = item.get("size")
    if size is not None and not (isinstance(size, str) and _SIZE.match(size.strip())):
        raise _err(f"{where}.size", f"expected WIDTHxHEIGHT, e.g. 320x256, got {size!r}")
    if size is not None and not all(MIN_IMAGE_SIDE <= int(v) <= MAX_IMAGE_SIDE for v in size.strip().split("x")):
        raise _err(f"{where}.size", f"{size!r}: width and height must be {MIN_IMAGE_SIDE}..{MAX_IMAGE_SIDE} px "
                                    "(as `t2m run --size`)")
    opt = {k: _path(item[k], base, f"{where}.{k}") for k in ("prior", "gt") if item.get(k) is not None}
    return SequenceSpec(name=name, path=path, size=size.strip() if size else None, **opt)


def _setting(name: Any, value: Any, default_priors: tuple[str, ...], where: str) -> SettingSpec:
    name = _name(name, where)
    if isinstance(value, dict):
        _unknown(value, _SETTING_KEYS, f"{where}.{name}")
        priors = _priors(value["priors"], f"{where}.{name}.priors") if "priors" in value else default_priors
        return SettingSpec(name, _str_list(value.get("set"), f"{where}.{name}.set"), priors)
    return SettingSpec(name, _str_list(value, f"{where}.{name}"), default_priors)


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    seeds = [value] if isinstance(value, int) and not isinstance(value, bool) else value
    if (not isinstance(seeds, list) or not seeds
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**31 for s in seeds)):
        raise _err(where, f"expected a non-empty list of integers 0..2^31-1, got {value!r}")
    if len(set(seeds)) != len(seeds):
        raise _err(where, f"repeated seed in {value!r}")
    return tuple(seeds)


def _retries(value: Any, where: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_RETRIES:
        raise _err(where, f"expected an integer 0..{MAX_RETRIES}, got {value!r}")
    return value


def parse_manifest(data: dict[str, Any], source: str | Path = "manifest", base: str | Path | None = None) -> Manifest:
    """Check a manifest's mapping and resolve its paths (against ``base``, default the source's folder).

    Raises:
        InputError: naming ``source`` and the entry: unknown key, bad name, duplicate, bad prior level,
            a prior level without a prior or GT to start from, or a configuration that does not validate.
    """
    src = str(source)
    base = Path(base) if base is not None else Path(src).absolute().parent
    if not isinstance(data, dict):
        raise _err(src, "expected a mapping with `sequences:`")
    _unknown(data, _TOP_KEYS, src)
    seqs = data.get("sequences")
    if not isinstance(seqs, list) or not seqs:
        raise _err(src, "`sequences:` must be a non-empty list (paths, or mappings with `path:`)")
    sequences = tuple(_sequence(s, base, f"{src}: sequences[{i}]") for i, s in enumerate(seqs))
    default_priors = _priors(data["priors"], f"{src}: priors") if "priors" in data else ("none",)
    raw = data.get("settings")
    if raw is None:
        raw = {"default": []}
    if not isinstance(raw, dict) or not raw:
        raise _err(f"{src}: settings", "expected a mapping name -> list of --set overrides (or {set:, priors:})")
    settings = tuple(_setting(k, v, default_priors, f"{src}: settings") for k, v in raw.items())
    m = Manifest(source=src, sequences=sequences, settings=settings,
                 seeds=_seeds(data.get("seeds", [0]), f"{src}: seeds"),
                 config=_path(data["config"], base, f"{src}: config") if data.get("config") is not None else None,
                 overrides=_str_list(data.get("set"), f"{src}: set"),
                 seed_keys=_str_list(data.get("seed_keys"), f"{src}: seed_keys"),
                 retries=_retries(data.get("retries"), f"{src}: retries"))
    _check(m)
    return m


def _check(m: Manifest) -> None:
    """Unique names and folders, prior sources, and every setting's configuration (as `t2m run` loads it)."""
    from t2m.config import load_config
    from t2m.errors import ConfigError

    names = [s.name for s in m.sequences]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _err(m.source, f"sequence name(s) {', '.join(dup)} used twice (give each a distinct `name:`)")
    labels = [_label(s.name, p) for s in m.settings for p in s.priors]
    dup = sorted({n for n in labels if labels.count(n) > 1})
    if dup:
        raise _err(m.source, f"setting folder(s) {', '.join(dup)} would be used twice; rename a setting")
    for seq in m.sequences:
        levels = sorted({p for s in m.settings for p in s.priors} - {"none"})
        if levels and seq.prior is None and seq.gt is None:
            raise _err(f"{m.source}: sequence {seq.name}", f"prior level(s) {', '.join(levels)} need its "
                       "`prior:` (or `gt:`) to start from")
    # The seed enters a configuration only through seed_keys, and every key's limits are a range with
    # an optional parity (t2m.config.Limit): the lowest, the highest, an even and an odd seed stand for
    # all of them (100 000 seeds: at most four loads a setting).
    seeds = _representative_seeds(m.seeds) if m.seed_keys else [m.seeds[0]]
    for s in m.settings:
        for seed in seeds:
            try:
                load_config(m.config, _overrides(m, s, seed))
            except ConfigError as exc:
                raise _err(f"{m.source}: setting {s.name}", str(exc)) from None


def _representative_seeds(seeds: tuple[int, ...]) -> list[int]:
    """The lowest, the highest, the first even and the first odd of ``seeds``."""
    picks = {min(seeds), max(seeds)}
    for parity in (0, 1):
        picks.update(next(([s] for s in seeds if s % 2 == parity), []))
    return sorted(picks)


def _label(setting: str, prior: str) -> str:
    return setting if prior == "none" else f"{setting}-{prior}"


def _overrides(m: Manifest, s: SettingSpec, seed: int) -> tuple[str, ...]:
    return m.overrides + s.overrides + tuple(f"{k}={seed}" for k in m.seed_keys)


def load_manifest(path: str | Path) -> Manifest:
    """Read and check the manifest file at ``path`` (relative paths in it: against its folder)."""
    from t2m.io.batch import read_manifest

    return parse_manifest(read_manifest(path), source=path)


def with_options(m: Manifest, overrides: tuple[str, ...] | list[str] = (), config: str | Path | None = None
                 ) -> Manifest:
    """The manifest under the command line's ``--set`` (after its own) and ``--config`` (instead of its own).

    What ``t2m batch`` runs and what ``t2m batch --plan`` lists are the cells of this manifest, so a
    cell is "done" in the plan exactly when the batch would skip it.

    Raises:
        InputError: naming the manifest and the setting: an unknown key, a bad value, a missing
            ``--config`` file (each cell's configuration is loaded as ``t2m run`` would).
    """
    if not overrides and config is None:
        return m
    from dataclasses import replace

    m = replace(m, overrides=m.overrides + tuple(overrides),
                config=str(config) if config is not None else m.config)
    _check(m)
    return m


def plan_cells(m: Manifest) -> list[Cell]:
    """Every cell, in manifest order: sequence, then setting and prior level, then seed."""
    cells = []
    for seq in m.sequences:
        for s in m.settings:
            for prior in s.priors:
                for seed in m.seeds:
                    def fill(p: str | None, seed: int = seed) -> str | None:
                        return None if p is None else p.format(seed=seed)

                    cells.append(Cell(sequence=seq.name, setting=_label(s.name, prior), seed=seed,
                                      data=fill(seq.path), prior_level=prior,
                                      prior_source=fill(seq.prior) or fill(seq.gt), gt=fill(seq.gt),
                                      size=seq.size, config=m.config, overrides=_overrides(m, s, seed)))
    return cells
