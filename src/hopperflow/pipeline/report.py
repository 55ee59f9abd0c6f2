"""The run report of the pipeline: :class:`hopperflow.runreport.PipelineReport` (it lives below
the readers, which fill it too; re-exported here where the pipeline's users look for it)."""
from __future__ import annotations

from ..runreport import PipelineReport, PipelineWarning

__all__ = ["PipelineReport", "PipelineWarning"]
