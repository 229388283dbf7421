"""The application layer: the `atmos-warp` command line (`app.cli`) and the demo (`app.demo`).

Dependencies point one way: `app` imports `atmos_warp`, `fit` and `render`; `fit` and `render`
import only `atmos_warp` (the physics, the tables and the geometry both share); `atmos_warp`
imports neither.
"""
