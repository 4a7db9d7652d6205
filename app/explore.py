"""The section 4.1 exploration experiment as Python calls: `explore` and `offline`.

A `Selection` names a preset of ``tacex_dsrl.explore_experiment.PRESETS`` and
what to change in it (scenes, variants, seeds, sizes, the bonus). `explore`
runs every (scene, variant, seed) of it: the reward-free exploration on the
scene's env from ``tasks`` (resuming a stopped run from its checkpoint), then
an offline learner on the relabelled buffer; then the summary table and the plots.
`offline` re-runs the offline phase on the kept buffers. Both own the rules
for runs already on disk: refuse, resume (skip what is done) or overwrite.

``tactile_noise`` / ``max_contact_force`` put each run's env behind
``tasks.tactile_noise.TactileNoise`` and, outside it, ``tasks.safety.ForceCap``
(which reads the sensor the explorer sees). Each run directory records them in
``sensor.json`` before it starts (a resume with another spec or cap is
refused), and its ``explore.json`` gets ``tactile_noise``,
``max_contact_force`` and ``safety`` (``ForceCap.stats``: per-episode peak
force, violations, interventions; for DrQ its online-return evaluation episodes
are included, they run on the same env). Without a cap the exploration env is
behind a measure-only ``ForceCap`` (``tasks.safety.REFERENCE_FORCE``,
``enforce=False``: the actions pass unchanged), so an uncapped run records the
same figures (``"enforced": false``, violations counted at 10 N). The exploration
checkpoint saves and restores the noise wrapper's sensor state and the cap's
per-episode counts, so a noisy or capped run resumes bit for bit and reports
the figures of all its steps (a checkpoint written before the counts were kept
reports those since the resume). The offline phase evaluates on an env with the same noise and cap.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tacex_dsrl import explore_experiment as ex
from tacex_dsrl.errors import UserError, user_input

Report = Callable[[str], None]
SENSOR_FILE = "sensor.json"  # a run's tactile noise spec and force cap, written before it starts


@dataclass(frozen=True)
class Selection:
    """Which experiment: a preset and the changes to it (None keeps the preset's).

    Args:
        preset: A key of ``tacex_dsrl.explore_experiment.PRESETS``.
        out: Output root (None: ``runs/explore-<preset>``).
        scenes: Scene names from ``tasks.EXPLORE_SCENES``.
        variants: Variant names (weights like ``"0,1,0"``, ``"random"``, ``"drq"``).
        seeds: Seeds.
        steps: Exploration env steps per run.
        offline_updates: Offline updates per run.
        offline_learner: ``"iql"`` or ``"sac"`` (``ExperimentConfig.offline_learner``).
        keep_buffers: Keep each run's buffer after its offline phase (False keeps the preset's).
        bonus: ``"intrinsic"`` or ``"maxinfo"`` (``DynamicsConfig.bonus``).
        aggregation: ``"norm"`` or ``"log_ratio"`` (``DynamicsConfig.aggregation``).
        threads: Torch CPU threads.
        tactile_noise: ``--tactile-noise`` spec (``tasks.tactile_noise.parse_noise_spec``); None: a clean sensor.
        max_contact_force: ``--max-contact-force`` cap in newtons (``tasks.safety.ForceCap``); None: no cap.
        num_envs: Envs per run, each in a worker process (``ExperimentConfig.num_envs``); None keeps the preset's.

    Raises:
        UserError: An unknown preset, a thread count below 1, a malformed noise spec or a cap that
            is not a force > 0.
    """

    preset: str = "short"
    out: Path | None = None
    scenes: tuple[str, ...] | None = None
    variants: tuple[str, ...] | None = None
    seeds: tuple[int, ...] | None = None
    steps: int | None = None
    offline_updates: int | None = None
    offline_learner: str | None = None
    keep_buffers: bool = False
    bonus: str | None = None
    aggregation: str | None = None
    threads: int = 1
    tactile_noise: str | None = None
    max_contact_force: float | None = None
    num_envs: int | None = None

    def __post_init__(self) -> None:
        if self.preset not in ex.PRESETS:
            raise UserError(f"unknown preset {self.preset!r}; accepted: {', '.join(ex.PRESETS)}")
        if self.threads < 1:
            raise UserError(f"threads must be >= 1, got {self.threads}")
        self.sensor()

    def sensor(self) -> dict:
        """``{"tactile_noise": canonical spec or None, "max_contact_force": cap or None}``, as runs record it.

        Raises:
            UserError: A malformed spec or a bad cap.
        """
        from app.evaluate import check_robustness

        noise, cap = check_robustness(self.tactile_noise, self.max_contact_force)
        return {"tactile_noise": noise, "max_contact_force": cap}

    @property
    def root(self) -> Path:
        """The output root."""
        return Path(self.out) if self.out is not None else Path("runs") / f"explore-{self.preset}"

    def config(self) -> ex.ExperimentConfig:
        """The preset with this selection's changes, validated by the config dataclasses.

        Raises:
            UserError: An unknown scene or variant, or a size the config refuses.
        """
        import tasks

        cfg = ex.PRESETS[self.preset]
        with user_input():
            changes = {
                k: getattr(self, k)
                for k in ("seeds", "steps", "offline_updates", "offline_learner", "num_envs")
                if getattr(self, k) is not None
            }
            if self.scenes is not None:
                changes["scenes"] = tasks.check_scenes(self.scenes)
            if self.variants is not None:
                changes["variants"] = ex.check_variants(self.variants)
            if self.keep_buffers:
                changes["keep_buffers"] = True
            dyn = {k: getattr(self, k) for k in ("bonus", "aggregation") if getattr(self, k) is not None}
            if dyn:
                learner = cfg.learner
                changes["learner"] = dataclasses.replace(learner, dynamics=dataclasses.replace(learner.dynamics, **dyn))
            return dataclasses.replace(cfg, **changes)


def scene_env(
    cfg: ex.ExperimentConfig,
    scene: str,
    seed: int,
    images: bool,
    sensor: dict | None = None,
    measure: bool = False,
):
    """The exploration env of ``scene`` with the experiment's episode length and start range.

    Args:
        cfg: Experiment sizes.
        scene: A name from ``tasks.EXPLORE_SCENES``.
        seed: Seed of the first reset (and of the tactile noise stream).
        images: Render the camera (only variants that read it).
        sensor: `Selection.sensor` (None: a clean sensor, no cap).
        measure: Without a cap, a measure-only ``ForceCap`` in its place (``app.evaluate.robust_env``).

    Returns:
        (the env, behind the noise and the cap if asked; the ``tasks.safety.ForceCap``, or None
        without a cap and ``measure``).
    """
    import tasks
    from app.evaluate import robust_env

    env = tasks.make_env(
        f"explore/{scene}",
        images=images,
        seed=seed,
        max_episode_steps=cfg.episode_steps,
        start_xy_range=cfg.start_xy_range,
    )
    sensor = sensor or {}
    try:
        wrapped, force_cap = robust_env(
            env, sensor.get("tactile_noise"), sensor.get("max_contact_force"), seed, measure=measure
        )
    except Exception:
        env.close()
        raise
    return wrapped, force_cap


def pool_env(cfg: ex.ExperimentConfig, scene: str, seed: int, images: bool, sensor: dict | None, i: int):
    """Env ``i`` of an N-env run of ``seed``, built inside its worker: `scene_env` with ``worker_seed(seed, i)``.

    Always behind a ``ForceCap`` (the cap, or a measure-only one), whose ``stats`` `explore_one` gathers.

    Module-level so that ``functools.partial(pool_env, cfg, scene, seed, images, sensor)`` pickles into the
    ``tacex_dsrl.vector.EnvPool`` workers.
    """
    from tacex_dsrl.vector import worker_seed

    return scene_env(cfg, scene, worker_seed(seed, i), images, sensor, measure=True)[0]


def scene_pool(cfg: ex.ExperimentConfig, scene: str, seed: int, images: bool, sensor: dict | None = None):
    """The ``cfg.num_envs`` envs of one run of ``scene`` in an ``EnvPool`` (env i seeded ``seed * 1000 + i``)."""
    from tacex_dsrl.vector import EnvPool

    return EnvPool(functools.partial(pool_env, cfg, scene, seed, images, sensor), cfg.num_envs)


def merge_safety(stats: list[dict]) -> dict:
    """One ``ForceCap.stats()`` summary of the N envs of a run (counts summed, peaks pooled)."""
    merged = dict(stats[0])
    for key in ("episodes", "steps", "interventions", "violations"):
        merged[key] = sum(s[key] for s in stats)
    merged["peak_force"] = [p for s in stats for p in s["peak_force"]]
    merged["intervention_rate"] = merged["interventions"] / merged["steps"] if merged["steps"] else 0.0
    merged["peak_force_max"] = max(merged["peak_force"], default=0.0)
    peaks = merged["peak_force"]
    merged["peak_force_mean"] = sum(peaks) / len(peaks) if peaks else 0.0
    return merged


def scene_reward(scene: str) -> Callable:
    """The downstream pick-and-place reward of ``scene``: object positions (n, n_obj, 3) -> rewards (n,)."""
    from tasks.explore.env import pick_place_reward

    return pick_place_reward(scene)


def explore_one(
    scene: str, variant: str, seed: int, cfg: ex.ExperimentConfig, out: Path, sensor: dict | None = None
) -> dict:
    """One exploration (or DrQ) run on the scene's env (resuming from ``out/checkpoint``).

    Args:
        scene: Scene name.
        variant: Variant name.
        seed: Run seed.
        cfg: Experiment sizes.
        out: The run directory.
        sensor: `Selection.sensor` (None: a clean sensor, no cap); recorded in ``out/sensor.json``.

    Returns:
        The metrics written to explore.json (with the sensor settings and ``safety``: the cap's
        ``ForceCap.stats``, or a measure-only one's without a cap; N envs merged by `merge_safety`).
    """
    sensor = sensor or {"tactile_noise": None, "max_contact_force": None}
    explorer = ex.as_variant(variant)
    if cfg.num_envs > 1:
        env, force_cap = scene_pool(cfg, scene, seed, explorer.images, sensor), None
    else:
        env, force_cap = scene_env(cfg, scene, seed, explorer.images, sensor, measure=True)
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / SENSOR_FILE).write_text(json.dumps(sensor, indent=1))
        result = ex.explore_run(env, scene, explorer, seed, cfg, out)
        if cfg.num_envs > 1:
            result["safety"] = merge_safety(env.call("stats"))
    finally:
        env.close()
    result.update(sensor)
    if force_cap is not None:
        result["safety"] = force_cap.stats()
    (out / "explore.json").write_text(json.dumps(result, indent=1))
    return result


def offline_one(scene: str, seed: int, cfg: ex.ExperimentConfig, out: Path, sensor: dict | None = None) -> dict:
    """The offline learner on the run's relabelled buffer, evaluated on the scene's env without images.

    Args:
        scene: Scene name.
        seed: Run seed (the evaluation env's is 10000 + seed).
        cfg: Experiment sizes.
        out: The run directory holding buffer.safetensors.
        sensor: `Selection.sensor` for the evaluation env (None: a clean sensor, no cap).

    Raises:
        UserError: ``out`` holds no exploration buffer.
    """
    if not (Path(out) / "buffer.safetensors").exists():
        raise UserError(
            f"no exploration buffer at {Path(out) / 'buffer.safetensors'}; run `tacex-dsrl explore` for it first"
        )
    env, _ = scene_env(cfg, scene, 10_000 + seed, False, sensor)
    try:
        return ex.offline_run(env, scene_reward(scene), scene, seed, cfg, out)
    finally:
        env.close()


def run_one(
    scene: str, variant: str, seed: int, cfg: ex.ExperimentConfig, out: Path, sensor: dict | None = None
) -> dict:
    """Explores (resuming), then trains offline on the relabelled buffer; skips what is done.

    Without ``cfg.keep_buffers`` the buffer is deleted once offline.json is written.

    Args:
        scene: Scene name.
        variant: Variant name.
        seed: Run seed.
        cfg: Experiment sizes.
        out: The run directory.
        sensor: `Selection.sensor` (None: a clean sensor, no cap).

    Returns:
        The run's merged explore.json and offline.json contents.
    """
    out = Path(out)
    done = out / "explore.json"
    result = json.loads(done.read_text()) if done.exists() else explore_one(scene, variant, seed, cfg, out, sensor)
    if (
        ex.as_variant(variant).offline
        and cfg.offline_updates
        and (out / "buffer.safetensors").exists()
        and not (out / "offline.json").exists()
    ):
        offline_one(scene, seed, cfg, out, sensor)
    if (out / "offline.json").exists():
        result.update(json.loads((out / "offline.json").read_text()))
        if not cfg.keep_buffers:
            (out / "buffer.safetensors").unlink(missing_ok=True)
    return result


def runs(cfg: ex.ExperimentConfig, root: Path) -> list[tuple[str, str, int, Path]]:
    """Every (scene, variant, seed, run directory) of the experiment, in the order they run."""
    return [(sc, v, s, ex.run_dir(root, sc, v, s)) for sc in cfg.scenes for v in cfg.variants for s in cfg.seeds]


def check_existing(
    todo: list[tuple[str, str, int, Path]],
    resume: bool,
    overwrite: bool,
    sensor: dict | None = None,
    num_envs: int | None = None,
) -> list[Path]:
    """The run directories to clear before running; refuses existing runs unless resuming or overwriting.

    Args:
        todo: The runs (`runs`).
        resume: Continue existing runs (skip finished ones, resume stopped ones); it wins over ``overwrite``.
        overwrite: Replace existing runs.
        sensor: `Selection.sensor`; a resumed run must have been written with the same one.
        num_envs: The runs' ``--num-envs``; a stopped run resumes only with the one it was written with
            (None: not checked).

    Raises:
        UserError: A run exists and neither ``resume`` nor ``overwrite`` is set, or a resumed run was
            written with another tactile noise spec, force cap or number of envs.
    """
    if resume:
        for *_, out in todo:
            check_sensor(out, sensor or {"tactile_noise": None, "max_contact_force": None})
            if num_envs is not None:
                check_num_envs(out, num_envs)
        return []
    existing = [out for *_, out in todo if out.exists() and any(out.iterdir())]
    if existing and not overwrite:
        raise UserError(
            f"{str(existing[0])!r} already holds a run; pass --resume to continue it or --overwrite to replace it"
        )
    return existing


def check_num_envs(out: Path, num_envs: int) -> None:
    """Refuses to resume the stopped run in ``out`` with another ``--num-envs`` than its checkpoint's.

    Raises:
        UserError: One sentence naming both numbers.
    """
    from tacex_dsrl.exploration import checkpoint_num_envs

    saved = checkpoint_num_envs(Path(out) / "checkpoint")
    if saved is not None and saved != num_envs and not (Path(out) / "explore.json").exists():
        raise UserError(
            f"--resume: {str(out)!r} was stopped at a checkpoint written with --num-envs {saved}, not {num_envs}; "
            "resume with the same --num-envs, or pass --overwrite or another --out"
        )


def check_sensor(out: Path, sensor: dict) -> None:
    """Refuses to resume the run in ``out`` with another tactile noise spec or force cap than it was written with.

    A run without ``sensor.json`` was written before the options existed: a clean sensor, no cap.

    Raises:
        UserError: One sentence naming both settings.
    """
    out = Path(out)
    if not out.is_dir() or not any(out.iterdir()):
        return
    try:
        saved = json.loads((out / SENSOR_FILE).read_text()) if (out / SENSOR_FILE).exists() else {}
    except ValueError:
        raise UserError(f"{str(out / SENSOR_FILE)!r} is not valid JSON; restore it or pass --overwrite") from None
    theirs = {k: saved.get(k) for k in ("tactile_noise", "max_contact_force")}
    if theirs != sensor:
        raise UserError(
            f"--resume: {str(out)!r} was written with --tactile-noise {theirs['tactile_noise'] or 'none'} "
            f"and --max-contact-force {theirs['max_contact_force'] or 'none'}, not "
            f"{sensor['tactile_noise'] or 'none'} and {sensor['max_contact_force'] or 'none'}; "
            "resume with the same options, or pass --overwrite or another --out"
        )


def explore(
    selection: Selection,
    resume: bool = False,
    overwrite: bool = False,
    summary_only: bool = False,
    report: Report = print,
) -> tuple[dict, list[Path]]:
    """Runs the selected exploration runs (and their offline phase), then writes the summary and plots.

    Every run directory is checked before the first run starts.

    Args:
        selection: The preset and its changes.
        resume: Skip finished runs and resume stopped ones from their checkpoint.
        overwrite: Replace runs that already exist.
        summary_only: Run nothing; summarize the finished runs under the root.
        report: Receives one line per finished run.

    Returns:
        The summary (``tacex_dsrl.explore_experiment.summarize``) and the plot paths.

    Raises:
        UserError: Bad selection, or an existing run without ``resume`` / ``overwrite``.
    """
    import torch

    cfg, root = selection.config(), selection.root
    torch.set_num_threads(selection.threads)
    sensor = selection.sensor()
    todo = [] if summary_only else runs(cfg, root)
    for out in check_existing(todo, resume, overwrite, sensor, cfg.num_envs):
        shutil.rmtree(out)
    for scene, variant, seed, out in todo:
        r = run_one(scene, variant, seed, cfg, out, sensor)
        offline = f", offline return {r['final_return']:.3f}" if "final_return" in r else ""
        report(
            f"{scene} {variant} seed {seed}: pad contact {r['pad_contact_frequency']:.3f} (last "
            f"{cfg.tail_fraction:.0%}), hand contact {r['hand_contact_frequency']:.3f}, grasps {r['grasp_counts']}"
            f"{offline}, {r['seconds']:.0f} s"
        )
    return _summarize(cfg, root)


def offline(selection: Selection, resume: bool = False, report: Report = print) -> tuple[dict, list[Path]]:
    """Trains one offline learner per explored run (DrQ excepted) on its relabelled buffer; writes summary and plots.

    Args:
        selection: The preset and its changes (the same as the exploration runs').
        resume: Skip runs whose offline.json exists (without it, they are trained again).
        report: Receives one line per trained run.

    Returns:
        The summary and the plot paths.

    Raises:
        UserError: Bad selection, or a run without its exploration buffer.
    """
    import torch

    cfg, root = selection.config(), selection.root
    cfg = dataclasses.replace(cfg, keep_buffers=True)
    torch.set_num_threads(selection.threads)
    for scene, variant, seed, out in runs(cfg, root):
        if not ex.as_variant(variant).offline or (resume and (out / "offline.json").exists()):
            continue
        r = offline_one(scene, seed, cfg, out, selection.sensor())
        report(
            f"{scene} {variant} seed {seed}: offline return {r['final_return']:.3f} "
            f"(relabelled reward sum {r['relabelled_reward_sum']:.1f}), {r['offline_seconds']:.0f} s"
        )
    return _summarize(cfg, root)


def _summarize(cfg: ex.ExperimentConfig, root: Path) -> tuple[dict, list[Path]]:
    from tacex_dsrl.plots import plot_all

    summary = ex.summarize(root, cfg)
    return summary, plot_all(summary, root, cfg.curve_window)
