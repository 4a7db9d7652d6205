"""``tacex-dsrl sweep`` as one Python call: a grid of runs on Ray Tune, resumable, with a results table.

A sweep is the grid tasks x variants (x weights) x seeds x every ``--set`` key
with several values. Each point is one Ray Tune trial and one run directory,
named from the config values that vary::

    <out>[/<key>=<value>__...]/<task>/<variant>/seed<k>/

(the layout ``tacex_dsrl.explore_experiment.run_dir`` uses under a root, so an
exploration sweep's roots summarize as ``tacex-dsrl explore`` runs do). Two
kinds of trials:

* ``train``: ``app.train.train`` (DSRL on a tactile LIBERO task), any variant of
  ``policies.dsrl.VARIANTS`` or ``app.ppo.PPO_VARIANTS`` (``dsrl-ppo``, ``dppo``). ``--set``
  keys are the paths of the run's config.json: ``request.<TrainRequest field>``,
  ``learner.<field path>`` (the variant's learner settings, ``learner_defaults``: e.g.
  ``learner.train.utd`` for SAC, ``learner.queries_per_rollout`` for dsrl-ppo,
  ``learner.dppo.scope`` for dppo), ``run.<DSRLConfig field>``.
* ``explore``: ``app.explore.run_one`` (reward-free exploration, then offline
  SAC) on a scene. ``--set`` keys are ``ExperimentConfig`` fields of the preset
  (``steps``, ``learner.train.utd``, ...).

Trials are restarted by Ray after a failure or a kill (``max_failures``) and
continue from their run directory's last checkpoint; a sweep run again skips
the trials whose run is finished and resumes the others. Ray runs locally by
default (a small local instance, no dashboard) or on a cluster (``address``);
on a cluster ``out`` must be a path every node shares, and the project must be
installed on every node. Each trial reports env steps/s, the latest success
rate, the bonus (DSRL's ``bonus/gain``, ``bonus/lambda``) and, at the end, its
summary figures with ``tune.report``, so Ray's trial table shows them. At the
end the sweep writes ``results.md`` / ``results.csv`` and ``app.plot``'s
figures under ``<out>/plots``.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import os
import shutil
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tacex_dsrl.errors import UserError, user_input

KINDS = ("train", "explore")
Report = Callable[[dict], None]


@dataclass(frozen=True)
class SweepRequest:
    """A sweep as the CLI describes it.

    Args:
        kind: ``"train"`` (DSRL on LIBERO tasks) or ``"explore"`` (exploration scenes).
        tasks: LIBERO task ids (``"58"``, ``"libero_90/58"``) for ``train``; scene names for ``explore``.
        variants: ``policies.dsrl.VARIANTS`` or ``app.ppo.PPO_VARIANTS`` names for ``train``; ``"0,1,0"``,
            ``"random"``, ``"drq"`` for ``explore``.
        seeds: Run seeds.
        sets: Config fields to set, ``(dotted key, values)``; a key with several values is a grid axis.
        weights: ``train`` only: bonus weights ``"w_v,w_iota,w_z"`` crossed with the variants
            (None: each variant's default).
        preset: ``explore`` only: the ``tacex_dsrl.explore_experiment.PRESETS`` entry the sets change.
        out: Sweep root: run directories, results.md / .csv, plots/, Ray Tune's own files in ``_tune``.
        address: Ray cluster address (None: a local Ray instance).
        cpus_per_trial: CPUs Ray reserves per trial (also the trial's torch threads).
        gpus_per_trial: GPUs Ray reserves per trial (a trial's ``run.device`` ``auto`` then picks CUDA).
        max_failures: Restarts of a failed or killed trial (each continues from its last checkpoint).
        max_concurrent: Trials running at once (None: as many as the resources allow).
        num_cpus: CPUs of the local Ray instance (None: this machine's).
        plots: Write ``app.plot``'s figures under ``<out>/plots`` at the end.

    Raises:
        UserError: An unknown kind, an empty axis, a repeated key or a resource below its minimum.
    """

    kind: str = "train"
    tasks: tuple[str, ...] = ("58",)
    variants: tuple[str, ...] = ("dsrl-tacex",)
    seeds: tuple[int, ...] = (0,)
    sets: tuple[tuple[str, tuple], ...] = ()
    weights: tuple[str | None, ...] = (None,)
    preset: str = "cpu"
    out: Path = Path("runs/sweep")
    address: str | None = None
    cpus_per_trial: float = 1.0
    gpus_per_trial: float = 0.0
    max_failures: int = 2
    max_concurrent: int | None = None
    num_cpus: int | None = None
    plots: bool = True

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise UserError(f"unknown sweep kind {self.kind!r}; accepted: {', '.join(KINDS)}")
        for name in ("tasks", "variants", "seeds", "weights"):
            if not getattr(self, name):
                raise UserError(f"the sweep needs at least one of {name}")
        if not all(isinstance(s, int) and s >= 0 for s in self.seeds):
            raise UserError(f"seeds must be integers >= 0, got {self.seeds!r}")
        keys = [k for k, _ in self.sets]
        if len(set(keys)) != len(keys) or any(not values for _, values in self.sets):
            raise UserError(f"each --set key once, with at least one value; got {keys}")
        if self.kind == "explore" and self.weights != (None,):
            raise UserError('--weights is for train sweeps; an explore sweep names weights as variants ("0,1,0")')
        if self.cpus_per_trial <= 0 or self.gpus_per_trial < 0 or self.max_failures < 0:
            raise UserError(
                "--cpus-per-trial must be > 0, --gpus-per-trial and --max-failures >= 0; got "
                f"{self.cpus_per_trial}, {self.gpus_per_trial}, {self.max_failures}"
            )
        if (self.max_concurrent is not None and self.max_concurrent < 1) or (
            self.num_cpus is not None and self.num_cpus < 1
        ):
            raise UserError("--max-concurrent and --num-cpus must be >= 1")


@dataclass(frozen=True)
class Trial:
    """One point of the grid, JSON-ready (Ray ships it to the worker that runs it).

    Args:
        kind: ``train`` or ``explore``.
        name: Unique name (the run directory relative to the sweep root).
        out: The run directory (absolute).
        task: LIBERO task or scene.
        variant: Variant name.
        seed: Run seed.
        weights: Bonus weights (``train``), or None.
        sets: Every ``--set`` key with this trial's value.
        preset: ``explore``: the preset.
        threads: Torch CPU threads.
        record: The attempts file (`attempts_file`).
    """

    kind: str
    name: str
    out: str
    task: str
    variant: str
    seed: int
    weights: str | None = None
    sets: dict = field(default_factory=dict)
    preset: str = "cpu"
    threads: int = 1
    record: str = ""


def parse_set(text: str) -> tuple[str, tuple]:
    """``"key=v1,v2"`` -> ``(key, (v1, v2))``; each value is read as JSON, else kept as a string.

    Commas inside brackets or quotes do not split (``sac.hidden=[64,64],[32,32]``).

    Args:
        text: One ``--set`` argument.

    Raises:
        UserError: No ``=``, an empty key or an empty value.
    """
    key, eq, values = text.partition("=")
    if not eq or not key.strip() or not values.strip():
        raise UserError(f"--set {text!r} is not of the form key=value[,value...] (e.g. learner.train.utd=2,4)")
    parts, depth, quote, cur = [], 0, False, ""
    for ch in values:
        if ch == '"':
            quote = not quote
        elif not quote and ch in "[{":
            depth += 1
        elif not quote and ch in "]}":
            depth -= 1
        if ch == "," and depth == 0 and not quote:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    if any(not p.strip() for p in parts):
        raise UserError(f"--set {text!r} has an empty value; separate values with single commas")
    return key.strip(), tuple(_value(p.strip()) for p in parts)


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def replace_path(obj: Any, changes: Mapping[str, Any], where: str = "") -> Any:
    """A config dataclass with fields at dotted paths replaced (``{"train.utd": 4}``), validated by its classes.

    A JSON list becomes a tuple where the field holds a tuple.

    Args:
        obj: A (nested) config dataclass.
        changes: Dotted field path -> value.
        where: Prefix of the paths, for messages.

    Raises:
        UserError: A path names no field (the sentence lists the accepted ones) or a value the config refuses.
    """
    names = {f.name for f in dataclasses.fields(obj)}
    direct: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for path, value in changes.items():
        head, _, rest = path.partition(".")
        if head not in names:
            raise UserError(
                f"--set {where}{path}: {type(obj).__name__} has no field {head!r}; accepted: {', '.join(sorted(names))}"
            )
        current = getattr(obj, head)
        if rest:
            if not dataclasses.is_dataclass(current):
                raise UserError(f"--set {where}{path}: {where}{head} is a value, not a section")
            nested.setdefault(head, {})[rest] = value
        else:
            direct[head] = tuple(value) if isinstance(current, tuple) and isinstance(value, list) else value
    for head, sub in nested.items():
        direct[head] = replace_path(getattr(obj, head), sub, f"{where}{head}.")
    with user_input():
        return dataclasses.replace(obj, **direct)


def _slug(value: Any) -> str:
    text = value if isinstance(value, str) else json.dumps(value, separators=(",", ""))
    return "".join(c if c.isalnum() or c in "-_.=," else "-" for c in text).replace(",", "")


def plan(req: SweepRequest) -> list[Trial]:
    """Every trial of the sweep, each checked (its configs built) before anything runs.

    Args:
        req: The sweep.

    Raises:
        UserError: A bad task, variant, weights or ``--set`` key or value (one sentence, naming it).
    """
    root = Path(req.out).resolve()
    axes = [k for k, v in req.sets if len(v) > 1]
    threads = max(1, int(req.cpus_per_trial))
    trials = []
    for values in itertools.product(*(v for _, v in req.sets)):
        sets = dict(zip((k for k, _ in req.sets), values))
        sub = root / "__".join(f"{k}={_slug(sets[k])}" for k in axes) if axes else root
        for task, variant, weights, seed in itertools.product(req.tasks, req.variants, req.weights, req.seeds):
            out = _run_dir(req.kind, sub, task, variant, weights, seed)
            trial = Trial(
                req.kind,
                str(out.relative_to(root)),
                str(out),
                str(task),
                variant,
                seed,
                weights,
                _absolute_paths(sets),
                req.preset,
                threads,
                str(root / "_trials" / (str(out.relative_to(root)).replace("/", "__") + ".json")),
            )
            build(trial)
            trials.append(trial)
    names = [t.name for t in trials]
    if len(set(names)) != len(names):
        raise UserError("two trials of the sweep would share a run directory; give each task, variant and seed once")
    return trials


def _run_dir(kind: str, root: Path, task: str, variant: str, weights: str | None, seed: int) -> Path:
    if kind == "explore":
        from tacex_dsrl.explore_experiment import run_dir

        return run_dir(root, task, variant, seed)
    name = variant + (f"-{_slug(weights)}" if weights else "")
    return root / f"libero_90-{str(task).strip().rpartition('/')[2]}" / name / f"seed{seed}"


def _absolute_paths(sets: dict) -> dict:
    """Local policy and tokenizer directories as absolute paths (Ray Tune runs trials in their own directory)."""
    out = dict(sets)
    for key in ("request.policy", "request.tokenizer"):
        if isinstance(out.get(key), str) and Path(out[key]).exists():
            out[key] = str(Path(out[key]).resolve())
    return out


def build(trial: Trial, resume: bool = False):
    """The typed configs of a trial: ``(TrainRequest, learner settings, DSRLConfig)`` or ``ExperimentConfig``.

    The learner settings are ``learner_defaults(variant)`` with the trial's ``learner.*`` keys set: a
    ``LearnerConfig`` for the DSRL-SAC family, ``PPOConfig`` / ``DPPOSettings`` for ``dsrl-ppo`` / ``dppo``.

    Args:
        trial: The trial.
        resume: ``train``: the request continues its run directory.

    Raises:
        UserError: A bad task, variant, weights, or ``--set`` key or value.
    """
    if trial.kind == "explore":
        from app.explore import Selection

        fixed = sorted({"scenes", "variants", "seeds"} & set(trial.sets))
        if fixed:
            raise UserError(f"--set cannot change {', '.join(fixed)}: use --tasks (scenes), --variants, --seeds")
        cfg = Selection(
            preset=trial.preset, scenes=(trial.task,), variants=(trial.variant,), seeds=(trial.seed,)
        ).config()
        return replace_path(cfg, trial.sets)
    import tasks
    from app.ppo import PPO_VARIANTS
    from app.train import TrainRequest
    from policies.dsrl import make_variant
    from tacex_dsrl.dsrl import DSRLConfig
    from tacex_dsrl.weights import parse_weights

    parts: dict[str, dict] = {"request": {}, "learner": {}, "run": {}}
    for key, value in trial.sets.items():
        head, _, rest = key.partition(".")
        if head not in parts or not rest:
            raise UserError(
                f"--set {key}: a train sweep's keys start with request., learner. or run. "
                "(the sections of a run's config.json), e.g. learner.train.utd"
            )
        parts[head][rest] = value
    pinned = {"task", "variant", "weights", "out", "resume"} & set(parts["request"]) | {"seed"} & set(parts["run"])
    if pinned:
        raise UserError(
            f"--set cannot change {', '.join(sorted(pinned))}: use --tasks, --variants, --weights, --seeds, --out"
        )
    with user_input():
        weights = parse_weights(trial.weights) if trial.weights else None
    req = replace_path(
        TrainRequest(task=trial.task, variant=trial.variant, weights=weights, out=trial.out, resume=resume),
        parts["request"],
        "request.",
    )
    if req.variant not in PPO_VARIANTS:  # a PPO variant's weights were refused by TrainRequest already
        make_variant(req.variant, req.weights, explore_steps=req.explore_steps)  # weights it cannot use: refused now
    with user_input():
        tasks.parse_task_name(req.task)  # an unknown task: refused now, not in a worker
    learner = replace_path(learner_defaults(req.variant), parts["learner"], "learner.")
    run = replace_path(DSRLConfig(device="auto", seed=trial.seed), parts["run"], "run.")
    if "checkpoint_every" not in parts["run"]:  # as `tacex-dsrl train`: a checkpoint at every evaluation
        run = dataclasses.replace(run, checkpoint_every=run.eval_every)
    return req, learner, run


def learner_defaults(variant: str) -> Any:
    """A train trial's default learner settings, the object its ``--set learner.*`` keys change.

    DSRL-SAC variants: ``LearnerConfig``; ``dsrl-ppo``: ``PPOConfig``; ``dppo``: ``app.ppo.DPPOSettings`` (its
    ``dppo`` section is ``policies.dppo.DPPOConfig``). Each is the ``learner`` section of the run's config.json.

    Args:
        variant: The trial's variant.
    """
    from app.ppo import PPO_VARIANTS, ppo_config
    from tacex_dsrl.config import LearnerConfig

    return ppo_config(LearnerConfig(), variant) if variant in PPO_VARIANTS else LearnerConfig()


def finished(trial: Trial) -> bool:
    """Whether the trial's run is complete: summary.json (train); explore.json and, if due, offline.json (explore)."""
    out = Path(trial.out)
    if trial.kind == "train":
        return (out / "summary.json").is_file()
    from tacex_dsrl.explore_experiment import as_variant

    cfg = build(trial)
    offline_due = as_variant(trial.variant).offline and cfg.offline_updates > 0
    return (out / "explore.json").is_file() and (not offline_due or (out / "offline.json").is_file())


def attempts_file(trial: Trial) -> Path:
    """Where the trial's attempts (pid, host, start time) are recorded: ``<out>/_trials/<name>.json``."""
    return Path(trial.record)


def _record_attempt(trial: Trial) -> int:
    """Appends this attempt (pid, host, time) to the trial's attempts file; returns the attempt number."""
    path = attempts_file(trial)
    path.parent.mkdir(parents=True, exist_ok=True)
    record: dict[str, Any] = json.loads(path.read_text()) if path.is_file() else {"trial": trial.name, "attempts": []}
    record["attempts"].append({"pid": os.getpid(), "host": socket.gethostname(), "started": time.time()})
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(path)
    return len(record["attempts"])


def execute(trial: Trial, report: Report, poll_s: float = 5.0) -> dict:
    """Runs (or continues) one trial; reports its progress every ``poll_s`` seconds and its result at the end.

    Args:
        trial: The trial.
        report: Receives the metrics dicts (``ray.tune.report`` inside Ray).
        poll_s: Seconds between progress reports.

    Returns:
        The trial's result figures.
    """
    import torch

    torch.set_num_threads(trial.threads)
    attempt = _record_attempt(trial)
    outcome: dict = {}
    worker = threading.Thread(target=_run, args=(trial, outcome), daemon=True)
    progress = _Progress(trial)
    worker.start()
    while worker.is_alive():
        worker.join(poll_s)
        if worker.is_alive():
            report({**progress.read(), "attempt": attempt, "done": False})
    if "error" in outcome:
        raise outcome["error"]
    figures = result_figures(trial)
    step = figures.get("env_steps", figures.get("steps"))  # the run's own count (an explore run drops its checkpoint)
    result = {**progress.read(step), **figures, "attempt": attempt, "done": True}
    report(result)
    return result


def _run(trial: Trial, outcome: dict) -> None:
    try:
        if trial.kind == "explore":
            from app.explore import run_one

            run_one(trial.task, trial.variant, trial.seed, build(trial), Path(trial.out))
            return
        from app.train import train
        from tacex_dsrl.dsrl import RunDir

        out = Path(trial.out)
        resume = out.is_dir() and RunDir(out).resume_point(warn=False) is not None
        if not resume and out.is_dir():  # stopped before its first checkpoint: nothing to continue from
            shutil.rmtree(out)
        built = build(trial, resume=resume)
        assert isinstance(built, tuple)  # a train trial builds (request, learner config, run config)
        request, learner_cfg, run_cfg = built
        train(request, learner_cfg, run_cfg, progress=False)
    except BaseException as err:  # re-raised in the trial's main thread, where Ray sees it
        outcome["error"] = err


class _Progress:
    """Reads a running trial's files: env steps/s, latest success rate, bonus (DSRL: TensorBoard scalars)."""

    def __init__(self, trial: Trial) -> None:
        self.trial = trial
        self.events: Any = None  # tensorboard's EventAccumulator, built once the run writes events
        self.start, self.start_step = time.time(), self._step()[0] or 0  # a resumed attempt starts at its checkpoint

    def read(self, step: int | None = None) -> dict:
        """The metrics to report now (``step``: the env step, if known better than the files tell)."""
        seen, extra = self._step()
        step = step if step is not None else seen if seen is not None else self.start_step
        elapsed = time.time() - self.start
        return {
            "env_step": step,
            "env_steps_per_s": (step - self.start_step) / elapsed if elapsed > 0 else 0.0,
            **extra,
        }

    def _step(self) -> tuple[int | None, dict]:
        out = Path(self.trial.out)
        if self.trial.kind == "explore":
            state = out / "checkpoint" / "state.json"
            try:
                return int(json.loads(state.read_text())["step"]), {}
            except (OSError, ValueError, KeyError):
                return None, {}
        records = []
        try:
            records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x.strip()]
        except (OSError, ValueError):
            pass
        evals = [r for r in records if r.get("kind") == "eval"]
        extra = {"success_rate": evals[-1]["success_rate"]} if evals else {}
        extra.update(self._bonus(out / "tensorboard"))
        steps = [r["env_step"] for r in records if r.get("kind") == "episode"]
        return (steps[-1] if steps else None), extra

    def _bonus(self, directory: Path) -> dict:
        if not directory.is_dir():
            return {}
        try:
            from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

            if self.events is None:
                self.events = EventAccumulator(str(directory), size_guidance={"scalars": 1})
            self.events.Reload()
            tags = self.events.Tags().get("scalars", [])
            return {
                tag.replace("/", "_"): self.events.Scalars(tag)[-1].value
                for tag in ("bonus/gain", "bonus/lambda")
                if tag in tags
            }
        except Exception:  # progress is best effort: a half-written event file must not fail the trial
            return {}


def result_figures(trial: Trial) -> dict:
    """A finished trial's figures: summary.json's (train), or explore.json / offline.json's headline metrics."""
    out = Path(trial.out)
    if trial.kind == "train":
        if not (out / "summary.json").is_file():
            return {}
        s = json.loads((out / "summary.json").read_text())
        return {
            k: s.get(k)
            for k in (
                "final_return",
                "normalized_auc",
                "final_success_rate",
                "base_success_rate",
                "env_steps",
                "gradient_steps",
            )
        }
    result = {}
    for name in ("explore.json", "offline.json"):
        if (out / name).is_file():
            data = json.loads((out / name).read_text())
            result.update(
                {
                    k: data[k]
                    for k in (
                        "pad_contact_frequency",
                        "hand_contact_frequency",
                        "effective_objects",
                        "online_return",
                        "final_return",
                        "steps",
                    )
                    if k in data
                }
            )
    return result


def tune_trainable(config: dict, trials: Mapping[str, dict]) -> None:
    """The Ray Tune function trainable: runs trial ``config["trial"]`` (a name) and reports through ``ray.tune.report``.

    Args:
        config: The grid point, ``{"trial": name}`` (Ray's table shows the name).
        trials: Trial name -> `Trial` fields (passed with ``tune.with_parameters``).
    """
    from ray import tune

    execute(Trial(**trials[config["trial"]]), tune.report)


def results(trials: list[Trial], statuses: Mapping[str, str] | None = None) -> list[dict]:
    """One row per trial: name, status, attempts, its config values and its figures.

    Args:
        trials: The sweep's trials.
        statuses: Trial name -> status for the trials this invocation ran (others: finished / pending).
    """
    rows = []
    for t in trials:
        status = "finished" if finished(t) else (statuses or {}).get(t.name, "pending")
        path = attempts_file(t)
        attempts = len(json.loads(path.read_text())["attempts"]) if path.is_file() else 0
        config = {"task": t.task, "variant": t.variant, "weights": t.weights or "", "seed": t.seed}
        config.update({k: json.dumps(v) if not isinstance(v, str) else v for k, v in t.sets.items()})
        rows.append({"trial": t.name, "status": status, "attempts": attempts, **config, **result_figures(t)})
    return rows


def write_tables(rows: list[dict], out: Path) -> tuple[Path, Path]:
    """Writes ``results.md`` and ``results.csv`` under ``out``; returns both paths."""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    out.mkdir(parents=True, exist_ok=True)
    fmt = lambda v: "" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    md = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    md += ["| " + " | ".join(fmt(r.get(k)) for k in keys) + " |" for r in rows]
    (out / "results.md").write_text("\n".join(md) + "\n")
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    return out / "results.md", out / "results.csv"


def sweep(req: SweepRequest, log: Callable[[str], None] = print) -> list[dict]:
    """Runs every unfinished trial of the sweep on Ray Tune, then writes the results table and the plots.

    Args:
        req: The sweep.
        log: Receives one line on what runs and where the results are.

    Returns:
        The results rows (`results`).

    Raises:
        UserError: A bad sweep (checked for every trial before any runs), or Ray not installed.
    """
    trials = plan(req)
    pending = [t for t in trials if not finished(t)]
    log(f"sweep {req.out}: {len(trials)} trials, {len(trials) - len(pending)} finished, {len(pending)} to run")
    statuses = _run_on_ray(req, pending) if pending else {}
    rows = results(trials, statuses)
    paths = write_tables(rows, Path(req.out))
    log(f"results: {paths[0]}, {paths[1]}")
    done = [t.out for t in trials if finished(t)]
    if req.plots and done:
        from app.plot import plot

        written = plot(done, Path(req.out) / "plots")
        log(f"plots: {Path(req.out) / 'plots'} ({len(written['figures'])} figures)")
    return rows


def _run_on_ray(req: SweepRequest, pending: list[Trial]) -> dict[str, str]:
    """Runs the trials with a Ray Tune grid; returns trial name -> ``finished`` / ``failed: <error>``."""
    try:
        import ray
        from ray import tune
    except ImportError:
        raise UserError('the sweep needs Ray Tune: pip install "ray[tune]" (see constraints.txt for the pin)') from None
    started = not ray.is_initialized()
    if started:
        ray.init(**_init_args(req))
    try:
        resources = {"cpu": req.cpus_per_trial, "gpu": req.gpus_per_trial}
        tuner = tune.Tuner(
            tune.with_resources(
                tune.with_parameters(tune_trainable, trials={t.name: dataclasses.asdict(t) for t in pending}), resources
            ),
            param_space={"trial": tune.grid_search([t.name for t in pending])},
            tune_config=tune.TuneConfig(
                max_concurrent_trials=req.max_concurrent,
                trial_name_creator=lambda t: t.config["trial"].replace("/", "_"),
                trial_dirname_creator=lambda t: f"trial_{t.trial_id}",
            ),
            run_config=tune.RunConfig(
                name="_tune",
                storage_path=str(Path(req.out).resolve()),
                verbose=1,
                failure_config=tune.FailureConfig(max_failures=req.max_failures),
            ),
        )
        grid = tuner.fit()
        statuses = {}
        for r in (grid[i] for i in range(len(grid))):  # ResultGrid indexes; its stubs declare no __iter__
            name = (r.config or {})["trial"]  # every trial's config carries its name (param_space)
            statuses[name] = "finished" if r.error is None else f"failed: {str(r.error).strip().splitlines()[-1][:200]}"
        return statuses
    finally:
        if started:
            ray.shutdown()


def _init_args(req: SweepRequest) -> dict:
    """``ray.init`` arguments: a cluster address as given, else a small local instance that can import this project."""
    if req.address is not None:
        return {"address": req.address, "log_to_driver": True}
    root = str(Path(__file__).resolve().parents[1])
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    return {
        "num_cpus": req.num_cpus or os.cpu_count(),
        "num_gpus": None,
        "include_dashboard": False,
        "runtime_env": {"env_vars": {"PYTHONPATH": path}},
        "log_to_driver": True,
    }
