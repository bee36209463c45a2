"""Session reports a clinician signs: the report's data, its HTML page and PDF, sign-off, addenda,
verification, and a patient's export (docs/reports.md).

An edge module: it reads a session folder's files (docs/formats.md) and writes only under the
session's ``reports/`` folder (and the export's zip). It takes paths and plain values and returns
bytes or dicts, one function per route of the server:

=================================================  ==========================================
``GET /api/sessions/{id}/report``                   :func:`report_html` -> bytes (text/html)
``GET /api/sessions/{id}/report.pdf``               :func:`report_pdf` -> bytes
``GET /api/sessions/{id}/report.json``              :func:`report_data` -> dict
``PUT /api/sessions/{id}/report/note``              :func:`set_note` -> dict
``POST /api/sessions/{id}/report/sign``             :func:`sign_report` -> dict (the record entry)
``POST /api/sessions/{id}/report/addenda``          :func:`add_addendum` -> dict (the record entry)
``GET /api/sessions/{id}/report/verify``            :func:`verify_report` -> dict
``GET /api/patients/{id}/export.zip``               :func:`export_patient_zip` -> bytes
=================================================  ==========================================

Signers are ``(user_name, display_name)``; the changing functions take ``audit(action, target,
detail)`` (default :func:`no_audit`). Every refusal is a :class:`ReportError` whose message names
the file or field: :class:`ReportNotFound` (a route answers 404), :class:`ReportConflict` (signed
and locked, not signed yet, a session still running: 409), any other (422). The CLI prints it.
Imports stay light: matplotlib and ReportLab load when a figure or a PDF is drawn.
"""

from __future__ import annotations

from .data import ReportConflict, ReportError, ReportNotFound, build_report
from .export import export_patient, export_patient_zip, write_patient_export
from .signing import (MEANINGS, add_addendum, draft_report, no_audit, report_data, report_html, report_pdf,
                      report_status, set_note, sign_report, verify_report)

__all__ = ["MEANINGS", "ReportConflict", "ReportError", "ReportNotFound", "add_addendum", "build_report",
           "draft_report", "export_patient", "export_patient_zip", "no_audit", "report_data", "report_html",
           "report_pdf", "report_status", "set_note", "sign_report", "verify_report", "write_patient_export"]
