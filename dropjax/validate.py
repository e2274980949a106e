"""The validation idiom of every app: every bad setting named with its value, before any work.

`Checker(cfg)` reads settings by dotted key from a plain mapping (`plain` converts a Hydra
DictConfig), records what is wrong (`number`, `choice`, or `errors.append` for a check of the
app's own) and `fail_if_any` raises ONE `ConfigError` listing them all; apps turn it into one
message and exit status 2. `check_writable` checks a run directory the same way.

`ValidateFirst`, a Hydra callback each app's root config names, runs the app's settings check
before Hydra creates the run directory (`on_run_start`) or the sweep directory (every job of
a `-m` sweep, `on_multirun_start`): a bad setting writes nothing, not even an empty folder.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

__all__ = [
    "RUN_MARKER",
    "Checker",
    "ConfigError",
    "ValidateFirst",
    "cache_dir_error",
    "check_writable",
    "composition_error",
    "lookup",
    "output_name_error",
    "plain",
    "preflight_output",
    "probe_grid",
    "run_dir_taken",
    "unwritable_parent",
]

try:
    from hydra.experimental.callback import Callback as _Callback
except ImportError:  # pragma: no cover - hydra is a dependency
    _Callback = object


class ConfigError(ValueError):
    """A setting with a non-physical or unknown value."""


def plain(cfg) -> dict:
    """A plain dict of a Hydra/OmegaConf config (resolved), or of any mapping."""
    from omegaconf import OmegaConf

    if OmegaConf.is_config(cfg):
        return OmegaConf.to_container(cfg, resolve=True)
    return dict(cfg)


def lookup(d: dict, dotted: str, default=None):
    """`d["a"]["b"]` for `dotted = "a.b"`, or `default` where a key is absent."""
    cur: Any = d
    for k in dotted.split("."):
        if not isinstance(cur, dict) or k not in cur:
            return default
        cur = cur[k]
    return cur


class Checker:
    """Collects every bad setting (named with its value) before any work; `fail_if_any`
    raises one `ConfigError` listing them all. The validation idiom of every app."""

    def __init__(self, cfg: dict):
        self.cfg = cfg
        self.errors: list[str] = []

    def output_name(self, key):
        """An output file name that stays inside the run folder (see `output_name_error`)."""
        v = lookup(self.cfg, key)
        err = output_name_error(key, v)
        if err:
            self.errors.append(err)
        return v

    def number(self, key, default=None, positive=True, allow_zero=False):
        v = lookup(self.cfg, key, default)
        if isinstance(v, bool):  # float(True) is 1.0: a switch is not a number
            self.errors.append(f"{key} = {v!r}: must be a number, not true/false")
            return math.nan
        try:
            x = float(v)
        except (TypeError, ValueError):
            self.errors.append(f"{key} = {v!r}: must be a number")
            return math.nan
        if not math.isfinite(x):
            self.errors.append(f"{key} = {v!r}: must be finite")
        elif positive and (x < 0 or (x == 0 and not allow_zero)):
            self.errors.append(f"{key} = {v!r}: must be {'>= 0' if allow_zero else '> 0'}")
        return x

    def choice(self, key, choices, default=None):
        v = lookup(self.cfg, key, default)
        if v not in choices:
            self.errors.append(f"{key} = {v!r}: unknown; choose one of {list(choices)}")
        return v

    def fail_if_any(self):
        if self.errors:
            raise ConfigError("invalid configuration:\n  " + "\n  ".join(self.errors))


def probe_grid(fcfg):
    """A stand-in `GriddedWind` of a field config's extent (zeros, two heights), so the
    simulation's settings are checked before the field is generated."""
    import jax.numpy as jnp

    from .wind import GriddedWind

    return GriddedWind(uvw=jnp.zeros((fcfg.nt, 2, 3), jnp.float32),
                       t0=jnp.asarray(0.0), dt=jnp.asarray(fcfg.dt), z0=jnp.asarray(fcfg.dz),
                       dz=jnp.asarray(fcfg.dz * (fcfg.nz - 1)))


#: The file that marks a run folder as taken by one run (written exclusively, never removed):
#: a second run into the same folder is refused instead of mixing its files with the first's.
RUN_MARKER = ".dropjax_run.json"


def output_name_error(key: str, value) -> str | None:
    """Why an output file name is not a plain path inside the run folder, or None: names are
    relative, without `..`, and not empty, so that no setting writes (or clobbers) a file
    outside the run folder."""
    s = "" if value is None else str(value)
    if not s.strip():
        return f"{key} = {value!r}: must name a file inside the run folder"
    p = Path(s)
    if p.is_absolute() or ".." in p.parts or s.startswith("~"):
        return (f"{key} = {value!r}: must be a name inside the run folder (no absolute path, "
                f"no '..', no '~'); the run folder is set with hydra.run.dir")
    return None


def check_writable(out_dir, outputs=(), claim: bool = False) -> None:
    """The run directory can be created and written, or `ConfigError` naming it (before any
    work: nothing is computed for a run that could not be saved). Nothing is ever deleted
    here but the probe file this function itself created.

    `outputs`: the output names the run will write (each checked to stay inside `out_dir`).
    `claim` (the apps' run folders): take the folder for this run by writing `RUN_MARKER`
    exclusively; a folder that another run already took, or that already holds one of
    `outputs`, is refused, so two runs never leave one mixed folder. Without it (a script's
    output folder) the folder is only probed."""
    import json
    import os
    import tempfile
    import time

    out_dir = Path(out_dir)
    bad = [e for i, name in enumerate(outputs)
           if (e := output_name_error(f"output #{i + 1}", name))]
    if bad:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(bad))
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write_probe", dir=out_dir)
        os.close(fd)
        os.unlink(probe)  # our own probe, just made
    except OSError as err:
        raise ConfigError(f"output directory {out_dir} cannot be written: {err.strerror}") from None
    if not claim:
        return
    present = [str(n) for n in outputs if (out_dir / str(n)).exists()]
    if present:
        raise ConfigError(f"output directory {out_dir} already holds {', '.join(present)} of "
                          f"an earlier run; choose a new folder (hydra.run.dir=...), nothing "
                          f"is overwritten")
    info = {"pid": os.getpid(), "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                              time.gmtime())}
    try:
        with open(out_dir / RUN_MARKER, "x") as fh:
            json.dump(info, fh)
    except FileExistsError:
        raise ConfigError(f"output directory {out_dir} is already used by another run "
                          f"({_marker_text(out_dir)}); choose a new folder "
                          f"(hydra.run.dir=...), runs are never mixed") from None
    except OSError as err:
        raise ConfigError(f"output directory {out_dir} cannot be written: {err.strerror}") from None


def _marker_text(out_dir: Path) -> str:
    import json

    try:
        info = json.loads((out_dir / RUN_MARKER).read_text()[:1000])
        return f"started {info.get('started_utc', '?')} by process {info.get('pid', '?')}"
    except (OSError, ValueError, AttributeError):
        return RUN_MARKER


def run_dir_taken(run_dir) -> str | None:
    """A message if `run_dir` was already taken by a run (its `RUN_MARKER`), else None."""
    p = Path(run_dir)
    if (p / RUN_MARKER).exists():
        return (f"hydra.run.dir = {p}: already used by another run ({_marker_text(p)}); "
                f"choose a new folder, runs are never mixed")
    return None


def preflight_output(argv: list[str]) -> str | None:
    """Check, before Hydra creates it, that the run (or sweep) directory can be made: the
    deepest existing parent is a directory where a file can really be created (which also
    refuses /proc and /sys). Returns an error message naming the setting, or None. Hydra's
    own failure there is a traceback; this turns it into one line."""

    cands = [a.split("=", 1) for a in argv if a.startswith(("hydra.run.dir=", "hydra.sweep.dir="))]
    targets = [(k, Path(v)) for k, v in cands] or [("output directory", Path.cwd() / "outputs")]
    for key, path in targets:
        bad = unwritable_parent(path)
        if bad is None:
            continue
        p, why = bad
        if why in ("not_dir", "not_writable"):
            what = "a directory" if why == "not_dir" else "writable"
            return f"{key} = {path}: cannot be created, {p} is not {what}"
        return f"{key} = {path}: cannot be created in {p} ({why})"
    return None


def unwritable_parent(path: Path) -> tuple[Path, str] | None:
    """The deepest existing parent of the folder `path` (relative: to the working folder)
    and why no file can be created there ('not_dir', 'not_writable' or the OS's reason, which
    also refuses /proc and /sys), or None when one can."""
    import os
    import tempfile

    p = path if path.is_absolute() else Path.cwd() / path
    while not p.exists() and p != p.parent:
        p = p.parent
    if not p.is_dir():
        return p, "not_dir"
    if not os.access(p, os.W_OK | os.X_OK):
        return p, "not_writable"
    try:
        tempfile.TemporaryFile(dir=p).close()
    except OSError as err:
        return p, str(err.strerror)
    return None


def composition_error(config_name: str, argv: list[str]) -> str | None:
    """Why Hydra cannot compose the app's config from the command line `argv` (an unknown
    group option such as `optimizer=xyz`, an unknown key, an override that does not parse),
    as one line naming the setting and the options, or None. Hydra's own message there is a
    dozen lines (the search path) and exit status 1; the apps say it in one and exit 2.
    Command lines with Hydra flags other than `-m` (`--cfg`, `--help`, `-cn`, ...) are left
    to Hydra; in a `-m` sweep the sweep overrides are left to `ValidateFirst` (every job)."""
    flags = [a for a in argv if a.startswith("-")]
    if any(f not in ("-m", "--multirun") for f in flags):
        return None
    overrides = [a for a in argv if not a.startswith("-")]
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException, MissingConfigException
    from omegaconf.errors import OmegaConfBaseException

    from .configs import compose

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
        if flags:  # a sweep: its sweep overrides are composed per job by ValidateFirst
            overrides = [o.input_line for o in parsed if not o.is_sweep_override()]
        compose(config_name, overrides)
    except (HydraException, MissingConfigException, OmegaConfBaseException) as err:
        return hydra_error_line(err, overrides)
    return None


def hydra_error_line(err, overrides=()) -> str:
    """One line for Hydra's composition error `err`: an unknown group option as
    `group = 'value': unknown; choose one of [...]`, anything else its message without the
    config search path."""
    from hydra.errors import MissingConfigException

    if isinstance(err, MissingConfigException) and err.options and err.missing_cfg_file:
        group, _, value = str(err.missing_cfg_file).rpartition("/")
        key = next((o.split("=", 1)[0] for o in overrides
                    if o.split("=", 1)[0].lstrip("+~").split("@")[0] == group), group)
        return f"{key} = {value!r}: unknown; choose one of {list(err.options)}"
    text = str(err).split("Config search path")[0]
    if err.__cause__ is not None:
        text += "\n" + str(err.__cause__).splitlines()[0]
    return " ".join(ln.strip() for ln in text.splitlines() if ln.strip())


def cache_dir_error(setting=None) -> str | None:
    """Why the wind-field cache folder (`setting`, else `$DROPJAX_CACHE_DIR`, else the
    default) cannot hold the field, or None: the folder, or its deepest existing parent, must
    be a directory where a file can really be created (which refuses a file, /dev/null, /proc
    and a read-only folder), checked before the ~40 s of generating a field."""
    import os

    from .windfield.cache import default_cache_dir

    if setting not in (None, ""):
        key, path = "cache_dir", Path(str(setting)).expanduser()
    elif os.environ.get("DROPJAX_CACHE_DIR"):
        key, path = "DROPJAX_CACHE_DIR", Path(os.environ["DROPJAX_CACHE_DIR"]).expanduser()
    else:
        key, path = "the field cache (~/.cache/dropjax)", default_cache_dir()
    bad = unwritable_parent(path)
    if bad is None:
        return None
    p, why = bad
    way_out = "; set cache_dir=<folder> or DROPJAX_CACHE_DIR=<folder>"
    what = {"not_dir": f"{p} is not a folder", "not_writable": f"{p} is not writable"}.get(
        why, f"no file can be created in {p} ({why})")
    return f"{key} = {path}: cannot hold the wind-field cache, {what}{way_out}"



#: At most this many jobs of a sweep are checked before it starts (each is one compose).
MAX_SWEEP_JOBS_CHECKED = 256


class ValidateFirst(_Callback):
    """Hydra callback: the app's settings check before Hydra writes anything.

    **Arguments** (from the app's root config, `hydra.callbacks.validate`):
    - `check`: dotted name of a function `check(cfg)` (the task config, without `hydra`)
      that raises `ValueError` (`ConfigError`, `CalibrationError`) naming each bad setting.
    - `app`: the command name that starts the message.

    In a run, `on_run_start` checks the config before the run directory exists; in a
    multirun, `on_multirun_start` composes and checks every job of the basic sweeper (up to
    `MAX_SWEEP_JOBS_CHECKED`; another sweeper: the base config) before the sweep directory
    exists. A bad setting prints one message and exits with status 2.
    """

    def __init__(self, check: str, app: str):
        self.check_name, self.app = check, app

    def _check(self, config, label: str = "") -> None:
        import copy
        import importlib
        import logging
        import sys

        from omegaconf import open_dict

        logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)  # no "no TPU" line

        module, _, name = self.check_name.rpartition(".")
        check = getattr(importlib.import_module(module), name)
        task = copy.deepcopy(config)
        with open_dict(task):
            task.pop("hydra", None)
        try:
            check(task)
        except ValueError as err:
            print(f"{self.app}: {label}{err}", file=sys.stderr)
            sys.exit(2)

    def on_run_start(self, config, **kwargs) -> None:
        import sys

        self._check(config)
        from omegaconf import OmegaConf

        run_dir = OmegaConf.select(config, "hydra.run.dir", default=None)
        taken = run_dir_taken(run_dir) if run_dir else None
        if taken:  # before Hydra writes .hydra/ and the log into another run's folder
            print(f"{self.app}: {taken}", file=sys.stderr)
            sys.exit(2)

    def on_multirun_start(self, config, **kwargs) -> None:
        import sys

        jobs = _sweep_jobs(config)
        if jobs is None:
            self._check(config)
            return
        loader = _config_loader()
        for i, overrides in enumerate(jobs[:MAX_SWEEP_JOBS_CHECKED]):
            label = f"sweep job {i} ({' '.join(overrides)}): "
            try:
                job_cfg = loader.load_sweep_config(config, list(overrides))
            except Exception as err:  # noqa: BLE001 - Hydra's composition error, one line
                print(f"{self.app}: {label}{hydra_error_line(err, overrides)}", file=sys.stderr)
                sys.exit(2)
            self._check(job_cfg, label)


def _config_loader():
    from hydra.core.global_hydra import GlobalHydra

    return GlobalHydra.instance().config_loader()


def _sweep_jobs(config) -> list[list[str]] | None:
    """The override lists of the jobs of a basic-sweeper multirun, or None (another
    sweeper: its jobs are not known before it runs)."""
    from omegaconf import OmegaConf

    target = str(OmegaConf.select(config, "hydra.sweeper._target_", default=""))
    if not target.endswith("BasicSweeper"):
        return None
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = OmegaConf.select(config, "hydra.sweeper.params", default=None) or {}
    args = [f"{k}={v}" for k, v in params.items()]
    args += list(OmegaConf.to_container(config.hydra.overrides.task, resolve=False))
    parsed = OverridesParser.create(config_loader=_config_loader()).parse_overrides(args)
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]
