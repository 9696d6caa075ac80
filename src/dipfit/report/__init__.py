"""The report of a fit: one self-contained HTML file to hand to a colleague, a supervisor or a
reviewer, and a cohort's index of them.

- [`write_report`][dipfit.report.build.write_report]: a fit folder (``dipfit fit --out``,
  ``GainTable.save``) to one HTML file: the subject and body, the trial's quality, the analysis,
  the gain table with every flag explained, each step's measured and fitted angles with the
  residual, the take-over events, the model, a methods paragraph with its references and the
  data dictionary of ``gains.csv``. ``GainTable.report(path)`` writes the same page.
- [`write_cohort`][dipfit.report.build.write_cohort]: a cohort (``dipfit study cohort --out`` or a
  folder of fit folders) to an index page and a page per subject.
- [`detect`][dipfit.report.build.detect]: what ``dipfit report PATH`` was given.

The pages are rendered by the Jinja2 templates shipped in ``dipfit/report/templates/``; figures
are inlined PNGs, the style sheet is inlined, and nothing is fetched when the page opens.
"""

from dipfit.report.build import FitSource, detect, read_cohort, read_fit_folder, write_cohort, write_report

__all__ = ["FitSource", "detect", "read_cohort", "read_fit_folder", "write_cohort", "write_report"]
