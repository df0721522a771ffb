"""Reports: files and plots written from result objects."""

from workbench.reports.output import atomic_directory
from workbench.reports.run_report import report_dict, timeseries_columns, write_run

__all__ = ["atomic_directory", "report_dict", "timeseries_columns", "write_run"]
