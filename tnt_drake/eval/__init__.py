"""Closed-loop evaluation of planner presets in the simulator (the paper's Table I).

* :mod:`~tnt_drake.eval.courses` - held-out test courses (start, goal, terrain);
* :mod:`~tnt_drake.eval.closed_loop` - one episode (late commands, late maps) and a
  parallel, resumable run of planners x courses;
* :mod:`~tnt_drake.eval.metrics` - per-episode and per-planner metrics, Wilson intervals;
* :mod:`~tnt_drake.eval.report` - CSV, Markdown table and plots.

``tnt-drake evaluate`` (:mod:`tnt_drake.cli.evaluate_cmd`) is the command line.
"""

from tnt_drake.eval.closed_loop import ClosedLoopConfig, late_ticks, load_episodes, run_episode, run_evaluation
from tnt_drake.eval.courses import EVAL_TERRAIN_SEEDS, Course, check_held_out, make_course, make_courses
from tnt_drake.eval.metrics import aggregate, episode_metrics, wilson_interval
from tnt_drake.eval.report import markdown_table, summarise, write_report

__all__ = [
    "ClosedLoopConfig", "run_episode", "run_evaluation", "load_episodes", "late_ticks",
    "Course", "make_course", "make_courses", "check_held_out", "EVAL_TERRAIN_SEEDS",
    "episode_metrics", "aggregate", "wilson_interval",
    "summarise", "markdown_table", "write_report",
]
