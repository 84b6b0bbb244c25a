r"""The long-tail evaluation report of the SAIL example (SAIL §4: Tables 2–6, Figs. 4 and 7).

A run's predictions on an evaluation set are stored once as a `RunPredictions`
(``predictions.pt``); `compute_tables` turns one or more runs on the same samples into the
paper's tables, models side by side, and `write_report` writes them as Markdown
(``report.md``), tidy CSV (``tables/*.csv``) and plots (``plots/*.png``). The sections:

* **Overall** (Table 6): minADE_k and minFDE_k of the k most probable modes (k = 1, 5, 10,
  capped at K) and the miss rate MR_k at 2 m, with the final-step criterion (the paper's and
  Argoverse's MR) and the any-step criterion (nuScenes' ``MissRateTopK``).
* **By prediction error** (Table 2): minADE/minFDE of all K modes over Top 1–5 % / Rest / All,
  the samples ranked by $y_e$, the baseline's per-sample minFDE; ``error_vs_tail.png`` sweeps
  the tail size from 1 to 100 %.
* **By collision risk** (Table 3): the same per horizon, ranked by $y_r$ (inverse TTC);
  ``risk_horizon_heatmap.png`` (Fig. 4) shows one run's errors or the first run minus the
  second.
* **By driving state** (Table 4): per horizon, per `StateCategory` present, and All.
* **Worst cases** (Table 5): each model's Top 1–5 % by its own minFDE_5 (the model-agnostic
  protocol); ``worst_cases.png`` draws the scenes where the first run's minFDE is largest.
* **EFC stability** (Fig. 7): ``efc_stability.png``, the ARI between consecutive clusterings.

``python -m examples.sail report RUN_OR_FILE [RUN_OR_FILE ...] --out DIR [--title T]``
compares runs, e.g. full SAIL against an ablation or against constant velocity.
"""

from __future__ import annotations

from .cli import main
from .predictions import PREDICTIONS, RunPredictions
from .tables import compute_tables, horizon_steps
from .write import write_report

__all__ = [
    "PREDICTIONS",
    "RunPredictions",
    "compute_tables",
    "horizon_steps",
    "main",
    "write_report",
]
