"""Files: mission TOML, trajectory CSV + sidecar JSON, atomic writes, built-in examples.

- :mod:`slung.io.mission_toml`     -- :func:`load_mission`, TOML text in and out;
- :mod:`slung.io.csv_format`       -- the CSV columns and the sidecar checks;
- :mod:`slung.io.trajectory_files` -- :func:`write_plan`, :func:`write_trajectory_files`,
  :func:`read_trajectory_files`;
- :mod:`slung.io.examples`         -- the example missions (package data ``missions/``);
- :mod:`slung.io.crazyswarm`       -- :func:`export_crazyswarm`: Crazyswarm polynomial CSV
  (its numerics in :mod:`slung.io.piecewise`).
"""
