"""Estimation: from measurements to kinematic parameters, and what they are worth.

- :mod:`~calib.estimation.equations` — the loop-closure equations and the observation matrix;
- :mod:`~calib.estimation.observability` — rank, null directions and the gauge (conventions §11);
- :mod:`~calib.estimation.result` — an identification's result, its status and the rules a fit is held to;
- :mod:`~calib.estimation.backlash` — each leg's lost motion as a fit's unknown, the plate's and a set-up's;
- :mod:`~calib.estimation.identification` — the weighted least-squares identification;
- :mod:`~calib.estimation.adequacy` — signature tests of the residuals (conventions §17);
- :mod:`~calib.estimation.use` — the calibrated machine at use: the sources a statement holds beyond the covariance;
- :mod:`~calib.estimation.accuracy` — the accuracy a covariance predicts at the tool point;
- :mod:`~calib.estimation.reference_equations` — a set-up's rows, their exact Jacobian, held values and
  covariance, and poses that touch its references;
- :mod:`~calib.estimation.setup_fit` — a set-up's assessment (rank, statement) and its identification.

Layer 4: may import :mod:`calib.acquisition` (its measurement files), :mod:`calib.setup`,
:mod:`calib.machine` and the base modules.
"""
