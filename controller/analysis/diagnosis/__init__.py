"""Diagnosis of a session log: what the simulation gets wrong, the cause, the extended model, the gain.

Pure numerics (no files): :func:`~controller.analysis.diagnosis.core.diagnose` on a log's arrays.
The report writer is controller/analysis/diagnosis/report.py.
"""

from controller.analysis.diagnosis.core import (  # noqa: F401
    Diagnosis,
    DiagnosisError,
    Finding,
    LogData,
    check_log,
    check_session_log,
    diagnose,
)
