"""The run folder's layout: the name of every file a run keeps, each given once (conventions §13).

| name | what |
|---|---|
| ``design/`` | the design measured (a design folder, :mod:`calib.design.folder`) |
| ``settings.json`` | what ran: the command's settings |
| ``measurements.csv`` | the accepted rows, each written as it is measured |
| ``outcomes.csv`` | every configuration visited, a skipped one with the reason |
| ``calibrated.toml`` | the calibrated machine (an accepted identification only) |
| ``summary.json`` | the run's record (:mod:`calib.run.record`), written once, last |
| ``identification.json``, ``validation.json`` | the whole identification, the validation lines |
| ``report.md`` and :data:`PLOTS` | the report and its figures (a set-up run's: ``accuracy.png`` too) |
| ``ballbar/`` | a virtual run's ballbar traces, ``{model}-{plane}-{direction}.csv`` |
| ``accuracy.json`` | a virtual run's true tool-point errors over the working volume |
| ``truth.toml``, ``profile.toml`` | a virtual run's true machine and resolved profile of imperfections |
| ``run.rrd`` | a virtual run's rerun recording (a resumed session's: ``run-N.rrd``) |

A virtual run is written by ``testbed.lab``, which names its files from here too;
the report reads them where they are there.
"""

#: The design measured: a copy of its design folder.
DESIGN_FOLDER = "design"
#: What ran: the command's settings, as data.
SETTINGS_FILE = "settings.json"
#: The accepted rows (conventions §13's measurement file), appended to row by row.
MEASUREMENTS_FILE = "measurements.csv"
#: Every configuration visited, with why a skipped one was skipped (:class:`calib.run.procedure.OutcomeLog`).
OUTCOMES_FILE = "outcomes.csv"
#: The calibrated machine file, written for an accepted identification only.
CALIBRATED_FILE = "calibrated.toml"
#: The run's record (:class:`calib.run.record.RunRecord`), written once, last.
SUMMARY_FILE = "summary.json"
#: The whole identification: what the report needs and the summary does not hold.
IDENTIFICATION_FILE = "identification.json"
#: The validation lines.
VALIDATION_FILE = "validation.json"
#: The report, rebuilt from the files above (``hexcal report``).
REPORT_FILE = "report.md"
#: The report's figures (each where the run has what it shows).
PLOTS = (
    "condition-number.png",
    "validation.png",
    "convergence.png",
    "parameter-errors.png",
    "accuracy-map.png",
    "accuracy-volume.png",
    "residuals.png",
    "ballbar.png",
)
#: A run's ballbar traces, ``{model}-{plane}-{direction}.csv`` (:mod:`calib.checks.ballbar`).
BALLBAR_FOLDER = "ballbar"
#: A virtual run's per-pose true errors over the working volume (written by the testbed).
ACCURACY_FILE = "accuracy.json"
#: A virtual run's true machine.
TRUTH_FILE = "truth.toml"
#: A virtual run's resolved profile of imperfections.
PROFILE_FILE = "profile.toml"
#: A virtual run's rerun recording.
RECORDING_FILE = "run.rrd"
