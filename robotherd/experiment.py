"""The herding experiment on the MuJoCo testbed, with an off-screen video.

    python -m robotherd.experiment --policy sarsa
    python -m robotherd.experiment --policy grid-3x3 --grid 3x3 --robots 12 --no-video
    python -m robotherd.experiment --policy P --robots 20 --arena 4.8x3.0
    python -m robotherd.experiment --policy any-target --initial 10,0,0,0 --target 0,5,5,0
    python -m robotherd.experiment --policy sarsa --seeds 0-199 --workers 2 --out renders/campaigns/sarsa
    python -m robotherd.experiment --policy sarsa-robotherd-n100-d10 --safety decentral
    python -m robotherd.experiment --leader heuristic --grid 3x3 --robots 12 --initial 4,0,0,4,0,0,4,0,0 \
        --target 2,1,1,2,1,1,2,1,1 --no-video

``--leader heuristic`` (in place of ``--policy``, the spelling ``python -m robotherd.evaluate`` takes too) drives
the model-based heuristic leader (:mod:`robotherd.learning.heuristic`): any grid, fleet, start and target (robot
counts; default the 2x2 grid, 10 robots, 4,1,1,4 to 1,4,4,1), stopping at the exact target unless ``--mu`` or
``--tv`` is given.

The grid, the number of robots, the start and the target are the policy's task unless given (``--grid`` and
``--robots`` must then match the policy's; ``--initial`` may be any start with the policy's N). ``--target`` (robot
counts, as ``--initial``) may be any target a goal-conditioned policy can express, which the supervisor passes to
the policy at every iteration; a policy trained for one target takes only that one (another is refused, exit
status 2: it would herd to its own target and never stop). Every cell must
hold the whole fleet (the herding can gather it in one cell), so the fleet is refused, naming the most that fits
and the smallest arena of the same shape that holds it, when the goal slots of a cell of the ``--arena`` cannot take
it. Without ``--arena`` the arena is the Robotarium's 3.2 x 2.0 m where the fleet fits it, else the smallest of that
shape whose cells park the whole fleet with lanes between the robots (:data:`robotherd.testbed.arena.LANE_SPACING`:
9.5 x 5.9375 m for 100 robots on 2x2, 13.1 x 8.1875 m for 50 on 4x4).

``--safety`` picks the barrier certificate: ``central`` (one OSQP QP over every robot's wheels, pairs within
``--sensing-radius``; the reference) or ``decentral`` (each robot its own QP, seeing the robots within
``--sensing-radius``, default 0.5 m, which must exceed the safety radius; :mod:`robotherd.testbed.decentral`).

``--seeds`` (``0-199``, ``3``, ``0,5,9``) runs a *campaign* in place of the one run of ``--seed``: the same
experiment at every seed, without video, on ``--workers`` local processes or the Dask cluster of ``--scheduler``,
each run one line of ``--out``'s ``runs.jsonl``, then a summary and a figure; a rerun resumes it
(:mod:`robotherd.study.campaign`).

Exit status: 0 the target was reached, 1 it was not (within the iteration cap), 2 bad input (the video's path and
length included, checked before the run), 3 the video could not be rendered (no OpenGL backend starts), 130 or 143
interrupted by SIGINT or SIGTERM (the partial video is removed), 74 and 70 as every command
(:mod:`robotherd.cli`). A campaign: 0 every run finished (the summary says which reached the target), 1 some runs
failed (named on stderr; a rerun tries them again), 130 or 143 interrupted (the finished runs are kept).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from robotherd import cli, files
from robotherd.learning.policy import NeuralPolicy
from robotherd.study.campaign import parse_seeds, run_campaign, seeds_text, summary_markdown
from robotherd.study.cluster import default_workers, scheduler_address
from robotherd.study.trial import (
    MAX_GRID,
    MAX_ITERATIONS,
    build_supervisor,
    check_experiment,
    run_record,
    target_counts,
)
from robotherd.testbed import render
from robotherd.testbed.arena import MAX_SIDE
from robotherd.testbed.barriers import SAFETY, BarrierConfig

__all__ = ["main"]

PROG = "python -m robotherd.experiment"
RENDERS = Path("renders")
MAX_VIDEO_SECONDS = 4 * 3600.0
"""Longest video a run may be able to write (s): ``--speed`` and ``--max-iterations`` are refused beyond it."""


def _arena_size(text: str) -> tuple[float, float]:
    try:
        width, height = (float(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT in metres, e.g. 3.2x2.0") from None
    if not (np.isfinite(width) and np.isfinite(height) and width > 0 and height > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: the arena's width and height must be positive metres")
    if max(width, height) > MAX_SIDE:
        raise argparse.ArgumentTypeError(f"{text!r}: the arena's sides must be at most {MAX_SIDE:g} m")
    return width, height


def _seeds(text: str) -> tuple[int, ...]:
    try:
        return parse_seeds(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def experiment_arguments(parser: argparse.ArgumentParser) -> list[str]:
    """Add the options that define one experiment but its seed (policy, task, stop rule) to ``parser``; returns
    their names in the parsed namespace (what :mod:`robotherd.study.trial` reads, and a campaign's identity)."""
    first = len(parser._actions)  # argparse keeps its actions in order: the ones added below are the experiment's
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy",
                     help="a shipped policy name (sarsa, qlearning, ...) or the path of a policy .npz file")
    who.add_argument("--leader", choices=("heuristic",),
                     help="heuristic: the model-based heuristic leader on --grid, --robots, --initial, --target "
                          "(default 2x2, 10 robots, 4,1,1,4 to 1,4,4,1)")
    parser.add_argument("--beta", type=float, default=None,
                        help="probability that a robot in the leader's cell is sent to each neighbour cell on Stay "
                             "(default: the policy's)")
    parser.add_argument("--epsilon", type=cli.probability, default=0.0,
                        help="probability of a random action instead of the policy's greedy one")
    parser.add_argument("--max-iterations", type=cli.positive_int, default=200,
                        help=f"iteration cap (at most {MAX_ITERATIONS}: every iteration's record is kept)")
    parser.add_argument("--grid", type=cli.grid_shape, default=None, metavar="ROWSxCOLS",
                        help=f"the grid of cells, up to {MAX_GRID[0]}x{MAX_GRID[1]} (default: the policy's; a table "
                             "runs only on its own, a network leader on any)")
    parser.add_argument("--robots", type=cli.positive_int, default=None, metavar="N",
                        help="number of robots (default: the policy's N; a table runs only with its own N, a network "
                             "leader with any)")
    parser.add_argument("--initial", type=cli.count_list, default=None,
                        help="robots per cell at the start, cells row-major from the top left (default: the "
                             "policy's initial distribution, e.g. 4,1,1,4)")
    parser.add_argument("--target", type=cli.count_list, default=None,
                        help="robots per cell to herd to, cells row-major from the top left, e.g. 0,5,5,0 (default: "
                             "the policy's target); any a goal-conditioned policy expresses, else only the policy's "
                             "own")
    parser.add_argument("--arena", type=_arena_size, default=None, metavar="WxH",
                        help="arena width x height in metres, centred on the origin (default 3.2x2.0, the "
                             "Robotarium's, or, for a fleet that does not fit it, the smallest arena of its shape "
                             "whose every cell parks the whole fleet with lanes between the robots, e.g. "
                             "9.6x6.0 for 100 robots on 2x2)")
    parser.add_argument("--safety", choices=SAFETY, default="central",
                        help="barrier certificate: central (one OSQP QP over all robots, the reference) or "
                             "decentral (each robot its own QP over its wheels, seeing the robots within "
                             "--sensing-radius)")
    parser.add_argument("--sensing-radius", type=cli.positive_float, default=BarrierConfig.sensing_radius,
                        metavar="M", help="metres: the certificate sees (decentral) or holds (central) only the pairs "
                                          "of robots this close; above the safety radius "
                                          f"{BarrierConfig.safety_radius:g} m (default %(default)s)")
    stop = parser.add_mutually_exclusive_group()
    stop.add_argument("--mu", type=cli.positive_float, default=None,
                      help="stop when the MSE to the target is below MU (default: the policy's stop rule, e.g. its "
                           "exact target counts)")
    stop.add_argument("--tv", type=cli.positive_float, default=None,
                      help="stop when TV = 1/2 sum_v |S_v - T_v| <= TV, in (0, 1): the rule that scales with the grid "
                           "(default: the policy's stop rule)")
    return [action.dest for action in parser._actions[first:]]


def build_parser() -> cli.ArgumentParser:
    parser = cli.ArgumentParser(
        prog=PROG,
        description="Herd simulated differential-drive robots over the grid of cells of the arena with a trained "
                    "leader policy (its grid, N, start and target unless given): MuJoCo physics, OSQP barrier "
                    "certificates, counts read from the robots' poses. Prints one line per iteration and a Robotarium-style check of the run, and writes a video.",
        epilog="Exit status: 0 target reached, 1 not reached, 2 bad input, 3 video rendering unavailable, "
               "130/143 interrupted by SIGINT/SIGTERM (no partial video is left), 74 the video could not be "
               "written, 70 internal error. A campaign (--seeds): 0 every run finished, 1 some runs failed (a rerun "
               "tries them again), 130/143 interrupted (the finished runs are kept; the same command resumes).")
    parser.experiment_options = experiment_arguments(parser)
    seeds = parser.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=cli.non_negative_int, default=0,
                       help="seed of the supervisor (placement, leader start, epsilon draws, repulsion)")
    seeds.add_argument("--seeds", type=_seeds, default=None, metavar="SEEDS",
                       help="run a campaign: the experiment at every seed of SEEDS (0-199, 3, 0,5,9 or a mix), "
                            "without video, one line per run in OUT/runs.jsonl, then OUT/summary.json, summary.md "
                            "and campaign.png; a rerun resumes it")
    campaign = parser.add_argument_group("campaign (with --seeds)")
    campaign.add_argument("--out", type=Path, default=None, metavar="DIR",
                          help=f"the campaign's folder (default renders/campaigns/POLICY); {files.FOLDERS_CREATED}")
    where = campaign.add_mutually_exclusive_group()
    where.add_argument("--workers", type=cli.positive_int, default=None, metavar="N",
                       help=f"local worker processes (default one per CPU: {default_workers()}; 1 runs in this "
                            "process)")
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run on this Dask scheduler (tcp://host:8786) and its workers instead")
    video = parser.add_mutually_exclusive_group()
    video.add_argument("--video", type=Path, default=None,
                       help=f"video file to write, .mp4 (default renders/POLICY.mp4); {files.FOLDERS_CREATED}")
    video.add_argument("--no-video", action="store_true", help="run without rendering a video")
    parser.add_argument("--speed", type=cli.positive_float, default=4.0,
                        help="playback speed-up of the video: simulated seconds per video second (the longest "
                             f"possible video, at --max-iterations, must fit {MAX_VIDEO_SECONDS / 3600:g} h)")
    parser.add_argument("--size", default="1280x720", help="video size WIDTHxHEIGHT in pixels")
    parser.add_argument("--strict", action="store_true", help=cli.STRICT_HELP)
    parser.add_argument("--json", action="store_true", 
                        help="print one JSON object with the results last (of a campaign: its summary)")
    return parser


def _policy_label(name: str) -> str:
    return Path(name).stem if name.endswith(".npz") else name


class _Filming:
    """Feeds the recorder every control period and shows its frames on a progress bar (on a terminal only, below
    the iteration lines: :func:`robotherd.cli.progress`'s ``terminal_only``). A video that cannot be
    written (disk full, ffmpeg gone) is dropped and noted in ``failed``; the run goes on without it."""

    def __init__(self, recorder):
        self.recorder = recorder
        self.bar = cli.progress(unit="frame", desc="video", terminal_only=True)  # the iteration lines are progress
        self.failed: Exception | None = None
        self._open = True

    def __call__(self, testbed, status) -> None:
        if self._open:
            try:
                self.recorder(testbed, status)
            except Exception as error:  # noqa: BLE001 - the run is worth more than its video
                self.failed = error
                self.finish(keep=False)
                return
            self.bar.update(self.recorder.frames - self.bar.n)

    def finish(self, keep: bool) -> None:
        """Close the video (``keep``) or drop its partial file."""
        if not self._open:
            return
        self._open = False
        self.bar.close()
        if not keep:
            self.recorder.abort()
            return
        try:
            self.recorder.close()  # drops the partial file itself if it fails
        except Exception as error:  # noqa: BLE001 - as above
            self.failed = error


def _check_video_length(args, grid) -> None:
    """Refuse a ``--speed`` at which the longest possible run (every iteration a Stay whose drive times out, in
    ``grid``'s arena) makes a video over :data:`MAX_VIDEO_SECONDS`."""
    from robotherd.testbed.supervisor import SupervisorConfig, drive_timeout  # imports MuJoCo: after the GL backend

    defaults = SupervisorConfig()
    iteration = max(defaults.stay_hold_time + drive_timeout(grid), defaults.leader_move_time)  # simulated s
    longest = args.max_iterations * iteration / args.speed
    if longest > MAX_VIDEO_SECONDS:
        raise ValueError(f"--speed {args.speed:g}: the video could run to {longest:.3g} s ({args.max_iterations} "
                         f"iterations of up to {iteration:g} simulated s each), over the limit of "
                         f"{MAX_VIDEO_SECONDS:g} s; raise --speed to at least "
                         f"{args.max_iterations * iteration / MAX_VIDEO_SECONDS:.3g}, lower --max-iterations "
                         f"or use --no-video")


def _check_task(policy, task, strict: bool) -> None:
    """:func:`robotherd.cli.check_task` for a table (a goal-conditioned one was trained for this target too); a
    network leader was trained for many settings and runs in the one asked."""
    if not isinstance(policy, NeuralPolicy):
        cli.check_task(PROG, policy.for_target(task.target_fractions) if policy.goal_conditioned else policy, task,
                       strict)


def _campaign(args: argparse.Namespace, names: list[str]) -> int:
    """Run the campaign of ``--seeds`` (:func:`robotherd.study.campaign.run_campaign`), one line per finished run."""
    if args.video is not None:
        raise ValueError("--video: a campaign (--seeds) writes no video; film one run with --seed S")
    scheduler = None if args.scheduler is None else scheduler_address(args.scheduler)
    out = files.check_folder(args.out or RENDERS / "campaigns" / _policy_label(args.policy or args.leader), "--out")
    options = argparse.Namespace(**{name: getattr(args, name) for name in names})
    render.without_gl()  # before MuJoCo's import, here and in the local workers (they inherit the environment)
    first = build_supervisor(argparse.Namespace(**vars(options), seed=args.seeds[0]))  # every check, once
    task, policy = first.task, first.policy
    if args.leader is None:  # the heuristic plans for the task it is given
        _check_task(policy, task, args.strict)
    workers = args.workers or default_workers()
    where = f"the Dask scheduler at {scheduler}" if scheduler else (
        "this process" if workers == 1 else f"{workers} local worker processes")

    def start(todo: int, there: int) -> None:
        print(f"campaign of policy {policy!r}: seeds {seeds_text(args.seeds)}, {todo} runs to do ({there} in {out} "
              f"already) on {where}", flush=True)

    def report(row: dict, done: int, total: int) -> None:
        closest = "-" if row["min_distance"] is None else f"{row['min_distance']:.3f} m"
        print(f"[{done}/{total}] seed {row['seed']}: {'reached' if row['reached'] else 'NOT reached'} after "
              f"{row['iterations']} iterations; {row['collisions']} collisions, {row['boundary_violations']} boundary "
              f"violations, {row['not_arrived']} not arrived; closest centres {closest}; {row['wall_time']:.1f} s",
              flush=True)

    label = _policy_label(args.policy or args.leader)
    title = f"{label}: {task.n_agents} robots, {task.graph.shape[0]}x{task.graph.shape[1]} grid, {args.safety} safety"
    try:
        outcome = run_campaign(options, args.seeds, out, scheduler, workers, title, start, report)
    except cli.Interrupted as interrupt:
        print(f"{PROG}: interrupted by {interrupt}; the finished runs are kept in {out / 'runs.jsonl'}, the same "
              f"command resumes the campaign", file=sys.stderr)
        return cli.interrupt_status(interrupt.signum)
    print(f"{outcome.ran} runs now, {outcome.skipped} there already, in {outcome.seconds:.1f} s; wrote "
          f"{out / 'runs.jsonl'}, summary.json, summary.md, campaign.png")
    if outcome.summary is not None:
        print(summary_markdown(outcome.summary, title).split("\n", 2)[2], end="")  # less its title
        if args.json:
            print(json.dumps(outcome.summary))
    for seed, error in outcome.failed:
        print(f"{PROG}: the run of seed {seed} failed: {error}", file=sys.stderr)
    return 1 if outcome.failed else 0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.seeds is not None:
        return _campaign(args, parser.experiment_options)
    given = [f"--{name}" for name in ("out", "workers", "scheduler") if getattr(args, name) is not None]
    if given:
        parser.error(f"{given[0]} is a campaign's option: give --seeds too")
    checked = check_experiment(args)
    video = None
    if not args.no_video:
        video = args.video or RENDERS / f"{_policy_label(args.policy)}.mp4"
        grid = checked[3]
        size = render.parse_size(args.size, render.arena_aspect(grid.width, grid.height))
        files.check_output(video, "--video", (".mp4",))
        try:
            render.choose_gl_backend()
        except render.RenderError as error:
            print(f"{PROG}: error: {error}", file=sys.stderr)
            return 3
    else:
        render.without_gl()

    if video is not None:
        _check_video_length(args, checked[3])
    supervisor = build_supervisor(args, checked)
    task, policy, initial = supervisor.task, supervisor.policy, checked[1]
    if args.leader is None:  # the heuristic was trained for nothing: it plans for the task it is given
        _check_task(policy, task, args.strict)
    target = target_counts(task)
    print(f"policy {policy!r}; {task.n_agents} robots from {initial.tolist()} to {target}"
          f"{'' if task.exact else f' ({task.rule()})'}, beta {task.beta}, seed {args.seed}; "
          f"{supervisor.grid}, {args.safety} safety")

    def report(record) -> None:
        flag = " (epsilon)" if record.random else ""
        trouble = "" if record.consistent else f"  ! assigned {record.assigned}, not arrived {record.not_arrived}"
        cli.write_line(f"k={record.k:3d}  {record.action + flag:16s} counts {record.counts}  leader {record.leader}  "
                       f"t={record.sim_time:7.1f} s{trouble}")  # above the video's progress bar

    recorder = filming = None
    if video is not None:
        recorder = render.VideoRecorder(supervisor.testbed, video, task.target_fractions, supervisor.grid.counts,
                                        size=size, speed=args.speed)
        filming = _Filming(recorder)
    start = time.perf_counter()
    try:
        result = supervisor.run(on_period=filming, on_iteration=report)
        if filming is not None:
            filming.finish(keep=True)
    except BaseException:  # an interrupt included: no partial video is left
        if filming is not None:
            filming.finish(keep=False)
        raise
    if filming is not None and filming.failed is not None:
        lost, video = filming.failed, None
    else:
        lost = None
    wall = time.perf_counter() - start
    summary = run_record(supervisor, result, wall) | {
        "video": str(video) if video is not None else None,
        "video_frames": recorder.frames if recorder is not None else 0,
        "history": [r.to_dict() for r in result.history],
    }
    print(f"{'target reached' if result.reached else 'target NOT reached'} after {result.iterations} iterations: "
          f"counts {result.final_counts}; simulated {result.sim_time:.1f} s in {wall:.1f} s wall "
          f"({result.sim_time / max(wall, 1e-9):.0f}x real time)")
    closest = "-" if result.min_distance is None else f"{result.min_distance:.3f} m"
    print(f"check: {summary['collisions']} collisions, {summary['boundary_violations']} boundary violations, "
          f"{summary['saturations']} actuator saturations, {summary['qp_failures']} QP fallbacks, "
          f"{summary['not_arrived']} robots not arrived, {summary['count_mismatches']} count mismatches; closest "
          f"centres {closest}")
    if video is not None:
        print(f"video: {video}")
    if args.json:
        print(json.dumps(summary))
    if lost is not None:
        raise files.WriteFailed(f"--video {str(args.video or recorder.path)!r} could not be written "
                                f"({type(lost).__name__}: {str(lost).splitlines()[0] if str(lost) else ''}); the run "
                                f"went on without it, its results are above")
    return 0 if result.reached else 1


if __name__ == "__main__":
    cli.finish(cli.run(main, PROG))
