"""Evaluation of object estimates (detectors and trackers) against ground truth.

Matching (`match_frame`), RMSE of x, y, heading and speed and false negatives by distance
interval, per run and per scenario family (`Accumulator`, `evaluate_sequences`), tables
shaped like the paper's Tables II / III / V (`format_table` and friends), JSON
(`write_json`, atomic), Fig. 12-like trajectory plots (`plot_trajectories`) and intervals from the
bootstrap over runs (`bootstrap`, `paired_difference`). The exact
definitions are in `perception.evaluation.metrics` and `.matching`.
"""

from perception.evaluation.bootstrap import (
                                           BOOTSTRAP_METRICS,
                                           bootstrap,
                                           format_bootstrap,
                                           paired_difference,
)
from perception.evaluation.io import (
                                           METRICS_FORMAT,
                                           METRICS_FORMAT_VERSION,
                                           read_json,
                                           write_csv,
                                           write_json,
)
from perception.evaluation.matching import DEFAULT_GATE_M, FrameMatch, match_frame
from perception.evaluation.metrics import (
                                           HEADING_MODES,
                                           INTERVALS,
                                           Accumulator,
                                           EvaluationResult,
                                           Metrics,
                                           RunSequence,
                                           evaluate_sequences,
                                           heading_error,
)
from perception.evaluation.plots import plot_trajectories
from perception.evaluation.runs import (
                                           RunEgoMotion,
                                           ego_motion_of_run,
                                           frame_table_of_runs,
                                           frame_tables_of_runs,
                                           perceive_run,
                                           perceive_runs,
                                           run_label,
                                           truths_from_run,
)
from perception.evaluation.tables import (
                                           format_comparison_table,
                                           format_interval_table,
                                           format_run_table,
                                           format_table,
)

__all__ = [
    "BOOTSTRAP_METRICS", "DEFAULT_GATE_M", "HEADING_MODES", "INTERVALS", "METRICS_FORMAT", "METRICS_FORMAT_VERSION",
    "Accumulator", "EvaluationResult", "FrameMatch", "Metrics", "RunEgoMotion", "RunSequence",
    "bootstrap", "ego_motion_of_run", "evaluate_sequences", "format_bootstrap", "frame_table_of_runs", "frame_tables_of_runs", "format_comparison_table", "format_interval_table", "format_run_table", "format_table",
    "heading_error", "match_frame", "paired_difference", "perceive_run", "perceive_runs", "plot_trajectories", "read_json", "run_label",
    "truths_from_run", "write_csv", "write_json",
]
