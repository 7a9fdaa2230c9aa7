"""Evaluation and reports: the evaluation runner (``runner``: ``vpp4dc eval``), error metrics
(``metrics``), the HTML report (``report``) and the paper's sweeps (``sweep``). The runner's public names are re-exported here, where they lived
before the subpackages."""

from vpp4dc.evaluation.runner import (
    METRIC_KEYS,
    SPLITS,
    EvalSummary,
    EvalTask,
    MethodSpec,
    Progress,
    evaluate,
)

__all__ = ["METRIC_KEYS", "SPLITS", "EvalSummary", "EvalTask", "MethodSpec", "Progress", "evaluate"]
