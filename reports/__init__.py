"""Report tables and figures.

This package reads result tables (pandas) and writes figures and documents;
it imports no environment and no simulator.  ``reports.figures`` draws the
plots of the dissertation's studies (chapter 7 style) from their tables.
"""

from reports.report import write_report as write_report
