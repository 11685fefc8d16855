"""Write the slung notebooks (without outputs) with nbformat.

Run ``python notebooks/_build.py`` from anywhere; it rewrites ``notebooks/0*.ipynb``.
The notebooks save every figure into ``$SLUNG_NB_OUT`` (default: the current directory) and
display the saved PNG inline, so they run the same headless (nbclient, CI) and in Jupyter.
:data:`EXPECTED_FIGURES` lists the files each notebook must produce (used by
``tests/test_notebooks.py``).
"""

from __future__ import annotations

import os

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = os.path.dirname(os.path.abspath(__file__))

#: PNG files each notebook writes into $SLUNG_NB_OUT.
EXPECTED_FIGURES = {
    "01_flatness_fig3.ipynb": ("fig3_paths.png", "fig3_peaks.png", "fig3_time_series.png"),
    "02_planning.ipynb": ("planning_missions.png", "planning_dashboard.png", "planning_rotors.png",
                          "planning_min_vs_fixed.png", "planning_thrust_sweep.png"),
    "03_control.ipynb": ("control_fig4_snapshots.png", "control_fig5_fig6_errors.png",
                         "control_flip_derivatives.png", "control_verify_aggressive.png",
                         "control_verify_compare.png"),
}

SETUP = '''\
import os
import numpy as np
from matplotlib.figure import Figure
from IPython.display import Image, display

OUT = os.path.abspath(os.environ.get("SLUNG_NB_OUT", os.getcwd()))
os.makedirs(OUT, exist_ok=True)


def show(fig, name, dpi=100):
    """Save ``fig`` as OUT/name and display the PNG inline (works headless too)."""
    path = os.path.join(OUT, name)
    fig.savefig(path, dpi=dpi)
    display(Image(filename=path))
    return path'''


def md(text: str):
    return new_markdown_cell(text.strip("\n"))


def code(text: str):
    return new_code_cell(text.strip("\n"))


# --------------------------------------------------------------------------- 01
NB01 = [
    md(r"""
# 01 -- Differential flatness and the paper's Fig. 3

Sreenath, Lee, Kumar (2013), Section V-A.  The flat outputs are the load position and the
quadrotor yaw (Section III, Lemma 1).  The load follows the ellipse of eq. (46) with
$\psi \equiv 0$ (eq. 47):

$$x_L(t) = \big(A_x \sin(2\pi t/T_0),\ A_y \cos(2\pi t/T_0),\ A_z\big).$$

The paper only says $A_x < A_y$; we take **$A_x = 1$ m, $A_y = 1.5$ m, $A_z = 0$** and the
reference vehicle ($m_Q = 0.5$ kg, $m_L = 0.087$ kg, $l = 1$ m).  Every quadrotor state and
input comes out of the flatness map `dynamics.flatness.FlatnessMap` (one casadi Function);
`dynamics.fig3.circle_sweep` evaluates it for $T_0$ from 10 s down to 1 s.
"""),
    code(SETUP),
    code('''
from dynamics.params import VehicleParams
from dynamics.fig3 import circle_sweep, flyable_period, PAPER_T0_VALUES, DEFAULT_AX, DEFAULT_AY

params = VehicleParams.reference()
sweep = circle_sweep(params, PAPER_T0_VALUES, n=400)
assert sweep.success, sweep.message
print(f"A_x = {sweep.Ax} m, A_y = {sweep.Ay} m, A_z = {sweep.Az} m;",
      f"hover thrust (m_Q + m_L) g = {params.hover_thrust:.3f} N")
print(sweep.table())
'''),
    md(r"""
## Quadrotor paths in the paper's views

Blue: the load (the same ellipse for every period).  Red: the quadrotor, darker for shorter
periods.  At slow periods the quadrotor hovers 1 m above the load; as $T_0$ shrinks it has to
swing out and tilt to accelerate the load around the ellipse.
"""),
    code('''
import matplotlib as mpl

cmap = mpl.colormaps["Reds"]
colors = {p.T0: cmap(0.3 + 0.7 * i / max(1, len(sweep.periods) - 1))
          for i, p in enumerate(sorted(sweep.periods, key=lambda p: -p.T0))}

fig = Figure(figsize=(12, 10), layout="constrained")
ax3 = fig.add_subplot(2, 2, 1, projection="3d")
views = [(fig.add_subplot(2, 2, 2), (0, 1), "top view (x-y)"),
         (fig.add_subplot(2, 2, 3), (0, 2), "side view (x-z)"),
         (fig.add_subplot(2, 2, 4), (1, 2), "side view (y-z)")]
load = sweep.periods[0]
closed = lambda a: np.vstack([a, a[:1]])          # one full period, closed curve
for p in sweep.periods:
    xq = closed(p.xQ)
    ax3.plot(*xq.T, color=colors[p.T0], lw=1.2, label=f"$T_0$ = {p.T0:g} s")
    for ax, (i, j), _ in views:
        ax.plot(xq[:, i], xq[:, j], color=colors[p.T0], lw=1.2)
xl = closed(load.xL)
ax3.plot(*xl.T, color="tab:blue", lw=2.5, label="load")
for ax, (i, j), title in views:
    ax.plot(xl[:, i], xl[:, j], color="tab:blue", lw=2.5)
    ax.set_xlabel("xyz"[i] + " (m)"); ax.set_ylabel("xyz"[j] + " (m)")
    ax.set_aspect("equal"); ax.grid(alpha=0.3); ax.set_title(title)
ax3.set_xlabel("x (m)"); ax3.set_ylabel("y (m)"); ax3.set_zlabel("z (m)")
ax3.set_box_aspect((np.ptp(ax3.get_xlim()), np.ptp(ax3.get_ylim()), np.ptp(ax3.get_zlim())))
ax3.legend(fontsize="x-small", loc="upper left")
ax3.set_title("3D")
fig.suptitle(f"Fig. 3: quadrotor (red) tracking the load ellipse (blue), A_x = {sweep.Ax:g} m, "
             f"A_y = {sweep.Ay:g} m, T0 = 10 s ... 1 s")
show(fig, "fig3_paths.png")
'''),
    md(r"""
## How aggressive? Peaks against the period

Peak thrust, minimum tension, peak cable angle (swing of the load from the vertical), peak tilt
and peak body rate over one period.  The tension never drops: the load's acceleration is
horizontal, so $T = m_L\|\ddot x_L + g e_3\| \ge m_L g$; the minimum is
$m_L\sqrt{A_x^2 \omega^4 + g^2}$ with $\omega = 2\pi/T_0$.

With a thrust limit, the shortest flyable period follows by bisection (`flyable_period`).
"""),
    code('''
THRUST_MAX = 12.0            # N, about 2.1 x hover thrust
fly = flyable_period(params, THRUST_MAX, tol=1e-3)
print(fly.message)
for tm in (8.0, 10.0, 12.0, 15.0, 20.0):
    r = flyable_period(params, tm, tol=1e-3)
    print(f"thrust_max = {tm:5.1f} N -> shortest flyable period {r.T0:6.3f} s ({r.status})")

fine = circle_sweep(params, np.geomspace(10.0, 1.0, 40), n=200)
T = fine.T0_values
fig = Figure(figsize=(12, 7.5), layout="constrained")
axs = fig.subplots(2, 2)
a = axs[0, 0]
a.plot(T, fine.peak_thrust, "k-", label="peak thrust")
a.plot(T, fine.min_thrust, "k--", label="minimum thrust")
a.axhline(THRUST_MAX, color="crimson", ls="--", label=f"thrust_max = {THRUST_MAX:g} N")
a.axhline(params.hover_thrust, color="0.5", ls=":", label="hover thrust")
a.axvline(fly.T0, color="crimson", ls=":", label=f"flyable for T0 >= {fly.T0:.2f} s")
a.set_ylabel("thrust (N)")
a = axs[0, 1]
a.plot(T, fine.min_tension, color="tab:blue", label="minimum tension")
a.axhline(params.load_mass * params.gravity, color="0.5", ls=":", label="$m_L g$")
a.set_ylabel("tension (N)")
a = axs[1, 0]
a.plot(T, fine.peak_cable_angle_deg, color="tab:blue", label="peak cable angle")
a.plot(T, fine.peak_tilt_deg, color="tab:red", label="peak tilt")
a.set_ylabel("angle (deg)")
a = axs[1, 1]
a.semilogy(T, fine.peak_body_rate, color="purple", label="peak body rate (rad/s)")
a.semilogy(T, fine.min_yaw_margin, color="green", label="min $|b_3 \\\\times b_{1d}|$")
a.set_ylabel("rad/s  /  dimensionless")
for a in axs.ravel():
    a.set_xscale("log"); a.set_xlabel("period $T_0$ (s)"); a.grid(alpha=0.3, which="both")
    a.set_xticks([1, 1.5, 2, 3, 5, 7, 10])
    a.xaxis.set_major_formatter(mpl.ticker.ScalarFormatter())
    a.xaxis.set_minor_formatter(mpl.ticker.NullFormatter())
    a.legend(fontsize="small"); a.invert_xaxis()
fig.suptitle("Circle of eq. (46) through the flatness map: peaks against the period")
show(fig, "fig3_peaks.png")
'''),
    md(r"""
The body rate explodes near $T_0 = 1$ s for a second reason: with $\psi \equiv 0$,
$b_{1d} = e_1$, and at $t = T_0/4$ the thrust axis $R e_3$ tilts towards $+e_1$ to pull the load
round the tip of the ellipse; at $T_0 \approx 1$ s it is within half a degree of $b_{1d}$, the
singularity of the map ($b_2 = b_3 \times b_{1d}/\|b_3 \times b_{1d}\|$).  So the paper's
1-second trajectory is not just out of thrust range for this vehicle; it also needs a yaw
schedule that keeps away from $R e_3 \parallel b_{1d}$.

## Thrust and tension over one period
"""),
    code('''
fig = Figure(figsize=(12, 6), layout="constrained")
axs = fig.subplots(2, 2, sharex=True)
for p in sweep.periods:
    s = p.t / p.T0
    axs[0, 0].plot(s, p.f, color=colors[p.T0], label=f"{p.T0:g} s")
    axs[0, 1].plot(s, p.tension, color=colors[p.T0])
    axs[1, 0].plot(s, p.cable_angle_deg, color=colors[p.T0])
    axs[1, 1].plot(s, p.tilt_deg, color=colors[p.T0])
axs[0, 0].axhline(THRUST_MAX, color="crimson", ls="--")
for a, lab in zip(axs.ravel(), ("thrust f (N)", "tension T (N)", "cable angle (deg)",
                                "tilt (deg)")):
    a.set_ylabel(lab); a.grid(alpha=0.3)
for a in axs[1]:
    a.set_xlabel("t / T0")
axs[0, 0].legend(fontsize="x-small", ncol=2, title="T0")
show(fig, "fig3_time_series.png")
'''),
]

# --------------------------------------------------------------------------- 02
NB02 = [
    md(r"""
# 02 -- Planning with the flat outputs

`planner.api.plan(mission)` optimises the flat outputs (load position and yaw, paper
Section III) as splines; every state and input follows from the flatness map, so the limits
(thrust between `thrust_min` and `thrust_max` minus the control reserve, tension above
`tension_min`, optional tilt, cable angle, body rate and load speed limits, obstacles) are
constraints on the spline coefficients.  This notebook plans the built-in missions, looks at one
plan in detail, compares `min_time` with `fixed_time`, and sweeps `thrust_max`.
"""),
    code(SETUP),
    code("""
import dataclasses
import time

from dynamics.errors import SlungError
from slung import viz as plotting
from planner.api import plan
from slung.io.examples import list_examples, load_example


def example_names():
    listed = list_examples()
    items = listed.items() if isinstance(listed, dict) else listed
    return [it[0] if isinstance(it, (tuple, list)) else str(it) for it in items]


def active_constraints(res, margin=0.01):
    # constraints whose worst relative margin in the planner's dense check is below `margin`
    m = res.stats.get("dense_check_margins", {})
    return ", ".join(k for k, v in sorted(m.items(), key=lambda kv: kv[1]) if v < margin) or "-"


results, missions = {}, {}
print(f"{'mission':<14} {'mode':<10} {'duration s':>10} {'iters':>6} {'wall s':>7} "
      f"{'max f N':>8} {'upper N':>8} {'min T N':>8}  active constraints")
for name in example_names():
    mission = load_example(name)
    missions[name] = mission
    tic = time.perf_counter()
    try:
        res = plan(mission)
    except SlungError as exc:
        print(f"{name:<14} failed: {exc}")
        continue
    results[name] = res
    s = res.samples()
    lim = mission.limits
    print(f"{name:<14} {mission.objective.mode:<10} {res.duration:10.3f} "
          f"{res.stats.get('iterations', 0):6d} {time.perf_counter() - tic:7.2f} "
          f"{s['f'].max():8.3f} {lim.thrust_upper:8.3f} {s['tension'].min():8.3f}  "
          f"{active_constraints(res)}")
assert results, "no mission could be planned"
"""),
    md(r"""
## Load and quadrotor paths

Blue: the load, red: the quadrotor; the vehicle, its cable and the load are drawn at
intervals; grey spheres are obstacles (kept clear by the load, the cable and the quadrotor).
"""),
    code("""
names = list(results)
ncol = min(3, len(names))
nrow = -(-len(names) // ncol)
fig = Figure(figsize=(5.5 * ncol, 5.0 * nrow), layout="constrained")
for k, name in enumerate(names):
    ax = fig.add_subplot(nrow, ncol, k + 1, projection="3d")
    res = results[name]
    plotting.paths_3d(res.samples(), n_vehicles=6, obstacles=missions[name].obstacles, ax=ax,
                      waypoints=missions[name].waypoints,
                      title=f"{name}: {res.duration:.2f} s ({missions[name].objective.mode})")
show(fig, "planning_missions.png", dpi=80)
"""),
    md(r"""
## One plan in detail

The dashboard of `slung plan --plot` / `slung plot`: paths, and thrust, tension, tilt and
cable angle, body rate and load speed against the limits.  Dashed red: the mission's limits;
dotted orange: the bounds the planner actually uses after the control reserve.  A minimum-time
plan rides the reserved thrust bounds.
"""),
    code("""
detail = "obstacle" if "obstacle" in results else names[0]
res = results[detail]
fig = plotting.plan_figure(res.samples(), res.sidecar(), obstacles=missions[detail].obstacles)
show(fig, "planning_dashboard.png", dpi=80)
"""),
    md(r"""
## The rotors under the plan

Every built-in mission carries the reference vehicle's rotor model (arm 0.17 m, "x" layout,
drag-torque coefficient 0.016 m, 0.125..3 N per rotor; spec "Rotor model").  The planner reads
each rotor's thrust off the planned $(f, M)$ through the inverse mixer,
$f_i = A^{-1}(f, M)_i$ (`dynamics.rotors`), and keeps it inside the reserved range at every
constraint sample and at the dense check; the CSV carries `rotor_1..rotor_4`.  Below: the four
rotor thrusts of the detailed plan against the rotor limits (dashed) and the reserved bounds
(dotted), and the yaw moment against what the rotors can make at mid-range thrust.
"""),
    code("""
import numpy as np
from matplotlib.figure import Figure

s = res.samples()
lim = missions[detail].limits
rot = missions[detail].vehicle.rotors
fig = Figure(figsize=(9, 4.5))
ax1, ax2 = fig.subplots(1, 2)
for i in range(1, 5):
    ax1.plot(s["t"], s[f"rotor_{i}"], label=f"rotor {i}")
for v, ls in ((lim.rotor_thrust_min, "--"), (lim.rotor_thrust_max, "--"),
              (lim.rotor_lower, ":"), (lim.rotor_upper, ":")):
    ax1.axhline(v, color="crimson", ls=ls, lw=1)
ax1.set_xlabel("t (s)"); ax1.set_ylabel("rotor thrust (N)"); ax1.legend(fontsize="small")
auth = rot.max_moments(lim.rotor_lower, lim.rotor_upper)[2]
ax2.plot(s["t"], s["M"][:, 2], color="k", label="$M_z$")
ax2.axhline(auth, color="crimson", ls=":"); ax2.axhline(-auth, color="crimson", ls=":")
ax2.set_xlabel("t (s)"); ax2.set_ylabel("yaw moment (N m)"); ax2.legend(fontsize="small")
fi = np.column_stack([s[f"rotor_{i}"] for i in range(1, 5)])
print(f"rotor thrusts {fi.min():.3f} .. {fi.max():.3f} N, reserved range "
      f"{lim.rotor_lower:.3f} .. {lim.rotor_upper:.3f} N; |M_z| <= {np.abs(s['M'][:, 2]).max():.3g} N m")
assert fi.min() >= lim.rotor_lower - 1e-3 and fi.max() <= lim.rotor_upper + 1e-3
show(fig, "planning_rotors.png", dpi=80)
"""),
    md(r"""
## Minimum time against a fixed, longer duration

The same rest-to-rest mission planned as fast as the limits allow (`min_time`) and with a fixed
duration 1.6 times longer (`fixed_time`, minimum snap).  Thrust and tension against time
normalised by the duration.
"""),
    code("""
from planner.mission import Objective

base_name = "rest_to_rest" if "rest_to_rest" in missions else names[0]
base = missions[base_name]
fast_mission = dataclasses.replace(base, objective=dataclasses.replace(
    base.objective, mode="min_time", duration=None))
fast = plan(fast_mission)
slow_mission = dataclasses.replace(base, objective=dataclasses.replace(
    base.objective, mode="fixed_time", duration=1.6 * fast.duration))
slow = plan(slow_mission)
print(f"min_time: {fast.duration:.3f} s, fixed_time: {slow.duration:.3f} s")

lim = plotting.normalize_limits(base.limits)
fig = Figure(figsize=(12, 4.5), layout="constrained")
axs = fig.subplots(1, 2)
for res, lab, c in ((fast, "min_time", "tab:red"), (slow, "fixed_time", "tab:blue")):
    s = res.samples()
    axs[0].plot(s["t"] / res.duration, s["f"], color=c, label=f"{lab} ({res.duration:.2f} s)")
    axs[1].plot(s["t"] / res.duration, s["tension"], color=c, label=lab)
for key, ls in (("thrust_max", "--"), ("thrust_min", "--"), ("thrust_upper", ":"),
                ("thrust_lower", ":")):
    axs[0].axhline(lim[key], color="crimson" if ls == "--" else "darkorange", ls=ls, lw=1)
axs[1].axhline(lim["tension_min"], color="crimson", ls="--", lw=1, label="tension_min")
axs[0].set_ylabel("thrust f (N)")
axs[1].set_ylabel("tension T (N)")
for a in axs:
    a.set_xlabel("t / duration"); a.grid(alpha=0.3); a.legend(fontsize="small")
fig.suptitle(f"{base_name}: min_time against fixed_time")
show(fig, "planning_min_vs_fixed.png")
"""),
    md(r"""
## Free time allocation

By default (`PlanOptions(allocation="free")`, `planner/passage.py`) the times at which the load
passes the interior waypoints are decision variables of the NLP, so the optimiser moves time
from the segments where no limit binds to those where one does: every segment duration is
optimised.  `allocation="fixed"` keeps the square-root-of-distance allocation of earlier
versions.  Load speed against time for both, with the passage times dotted.
"""),
    code(r"""
am_name = "waypoints_3d" if "waypoints_3d" in results else names[-1]
free_plan = results[am_name]
tic = time.perf_counter()
fixed_plan = plan(missions[am_name], free_plan.options.replace(allocation="fixed"))
print(f"{am_name}: free allocation {free_plan.duration:.3f} s "
      f"({free_plan.stats['allocation']}), fixed allocation {fixed_plan.duration:.3f} s "
      f"({fixed_plan.stats['allocation']}, {time.perf_counter() - tic:.1f} s to plan)")
print("passage times free :", np.round(free_plan.waypoint_times, 3))
print("passage times fixed:", np.round(fixed_plan.waypoint_times, 3))
assert free_plan.duration <= fixed_plan.duration * (1 + 1e-6)

fig = Figure(figsize=(9, 4), layout="constrained")
ax = fig.subplots()
for res, lab, c in ((free_plan, "free", "tab:red"), (fixed_plan, "fixed", "tab:blue")):
    s = res.samples()
    ax.plot(s["t"], np.linalg.norm(s["vL"], axis=1), color=c,
            label=f"allocation {lab} ({res.duration:.2f} s)")
    for tw in res.waypoint_times[1:-1]:
        ax.axvline(tw, color=c, ls=":", lw=1)
ax.set_xlabel("t (s)"); ax.set_ylabel("load speed |v_L| (m/s)")
ax.grid(alpha=0.3); ax.legend(fontsize="small")
fig.suptitle(f"{am_name}: free against fixed passage times (dotted)")
show(fig, "planning_allocation.png")
"""),
    md(r"""
## Shrinking the thrust limit

The minimum-time rest-to-rest plan for a sweep of `thrust_max` values (`thrust_min` kept).
Less thrust headroom above hover, $(m_Q + m_L) g$, means less horizontal acceleration for the
load and the quadrotor, so the manoeuvre takes longer; when the reserved upper bound
`thrust_max - r (thrust_max - thrust_min)` approaches the hover thrust the mission becomes
infeasible.  With plenty of thrust the duration levels off: the tilt limit (the planner's
default 60 deg when the mission sets none) becomes the active constraint instead (see the
"active" list: constraints whose worst margin in the dense check is below 1 %).
"""),
    code("""
import matplotlib as mpl

veh = base.vehicle
hover = veh.hover_thrust
lim0 = base.limits
sweep = []
for factor in (2.4, 1.9, 1.55, 1.3):
    tmax = round(factor * hover, 2)
    m = dataclasses.replace(fast_mission, limits=dataclasses.replace(lim0, thrust_max=tmax))
    try:
        r = plan(m)
        sweep.append((tmax, r))
        print(f"thrust_max = {tmax:6.2f} N ({factor:.2f} x hover): duration {r.duration:.3f} s, "
              f"peak thrust {r.samples()['f'].max():.3f} N "
              f"(reserved bound {m.limits.thrust_upper:.3f} N); active: {active_constraints(r)}")
    except SlungError as exc:
        sweep.append((tmax, None))
        print(f"thrust_max = {tmax:6.2f} N ({factor:.2f} x hover): {type(exc).__name__}: {exc}")

fig = Figure(figsize=(12, 4.5), layout="constrained")
axs = fig.subplots(1, 2)
ok = [(tm, r) for tm, r in sweep if r is not None]
axs[0].plot([tm for tm, _ in ok], [r.duration for _, r in ok], "o-k")
for tm, r in sweep:
    if r is None:
        axs[0].axvline(tm, color="crimson", ls=":", label=f"infeasible at {tm:g} N")
axs[0].axvline(hover, color="0.5", ls="--", label="hover thrust")
axs[0].set_xlabel("thrust_max (N)"); axs[0].set_ylabel("minimum duration (s)")
for k, (tm, r) in enumerate(ok):
    s = r.samples()
    c = mpl.colormaps["viridis"](k / max(1, len(ok) - 1))
    axs[1].plot(s["t"], s["f"], color=c, label=f"thrust_max {tm:g} N")
    axs[1].axhline(dataclasses.replace(lim0, thrust_max=tm).thrust_upper, color=c, ls=":", lw=1)
axs[1].set_xlabel("t (s)"); axs[1].set_ylabel("thrust f (N)")
for a in axs:
    a.grid(alpha=0.3); a.legend(fontsize="small")
fig.suptitle(f"{base_name}: minimum time against thrust_max")
show(fig, "planning_thrust_sweep.png")
"""),
]

# --------------------------------------------------------------------------- 03
NB03 = [
    md(r"""
# 03 -- Closed-loop control: flip recovery (paper Figs. 4-6) and verification of a plan

**Section V-B.** The load-position controller of Proposition 3 (eqs. 36-38 on top of the load
attitude controller, eqs. 27-31, and the attitude controller, eq. 21; structure of Fig. 2)
recovers from a quadrotor flipped by 178 deg about the y axis, a load attitude error of
178 deg and a large load position error.  As in the paper, the command derivatives
$\dot q_c, \ddot q_c, \Omega_c, \dot\Omega_c$ are not computed: the controller uses the nominal
values from differential flatness (`derivatives="nominal"`), which causes the double peaks of
$\Psi_R$ and $\Psi_q$ in Fig. 6.

The paper does not give its desired load trajectory or the initial position error.  We use the
scenario of `tests/test_controllers.py`: the ellipse of eq. (46) ($A_x = 1$ m, $A_y = 1.5$ m,
$A_z = 0.5$ m, $T_0 = 6$ s), the load starting at rest at $(-1, 0.5, -1)$ m (2.1 m from
$x_L^d(0)$), thrust saturated to $[0, 15]$ N.  With the quadrotor upside down the load starts
*above* it, so the cable goes slack at once; our simulator is hybrid (Section II-C) and the
hybrid controller (`controllers.hybrid.HybridController`) flies the quadrotor position
controller while the cable is slack and Proposition 3 once it is taut again.  For comparison
we also fly the controller with the command derivatives computed (`derivatives="computed"`).
"""),
    code(SETUP),
    code("""
from controllers.gains import ControllerOptions
from controllers.hybrid import HybridController
from dynamics.flatness import FlatnessMap
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory
from dynamics.simulate import simulate
from dynamics.state import taut_state
from slung import viz as plotting


def rot_y(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


params = VehicleParams.reference()
T_FINAL = 12.0
reference = CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.5, T0=6.0, duration=T_FINAL)
fm = FlatnessMap(params)
flip = rot_y(np.radians(178.0))
x0 = taut_state(x_L=[-1.0, 0.5, -1.0], v_L=np.zeros(3),
                q=flip @ np.array([0.0, 0.0, -1.0]),       # load attitude error 178 deg
                omega=np.zeros(3), R=flip, Omega=np.zeros(3))   # quadrotor flipped 178 deg

runs = {}
for deriv in ("nominal", "computed"):
    opts = ControllerOptions(derivatives=deriv, saturate=True, thrust_min=0.0, thrust_max=15.0)
    ctrl = HybridController(params, reference, options=opts)
    sim = simulate(params, x0, "taut", ctrl, T_FINAL, dt=1e-3)
    assert sim.success, sim.message
    runs[deriv] = (sim, ctrl.monitor(sim.t, sim.full, sim.taut.astype(float)))
    print(f"{deriv}: {sim.message}; mode switches:",
          ", ".join(f"{e.kind} at {e.time:.3f} s" for e in sim.events[:4]),
          "..." if len(sim.events) > 4 else "")

sim, monitor = runs["nominal"]          # the paper's implementation
ref_samples = fm.at(reference, sim.t)
errors = plotting.tracking_errors(sim, ref_samples)
for tt in (0.0, 1.0, 2.0, 3.0, 6.0, 12.0):
    i = min(int(np.searchsorted(sim.t, tt)), sim.t.size - 1)
    print(f"t = {sim.t[i]:5.2f} s: |e_x| = {errors['ex_norm'][i]:.4f} m, "
          f"Psi_R = {monitor['Psi_R'][i]:.3g}, Psi_q = {monitor['Psi_q'][i]:.3g}")
"""),
    md(r"""
## Fig. 4: snapshots of the recovery

The executed load path (blue) converges to the desired one (dashed black); the quadrotor (red
path, drawn with its cable and load every 0.25 s during the first 3 s) starts upside down below
the load.
"""),
    code("""
flight = plotting.samples_from_simulation(sim, t_max=3.0)
fig = Figure(figsize=(9, 7), layout="constrained")
ax = fig.add_subplot(projection="3d")
n_snap = int(3.0 / 0.25) + 1
plotting.paths_3d(flight, n_vehicles=n_snap, ax=ax, arm_length=0.2, endpoints=False,
                  title="Fig. 4: flip recovery, first 3 s (vehicle every 0.25 s)")
desired = ref_samples["xL"][sim.t <= 3.0]
ax.plot(*desired.T, "k--", lw=1.2, label="desired load $x_L^d$")
ax.plot(*flight["xL"][0], "s", color="green", label="load at t = 0")
ax.legend(loc="upper left", fontsize="small")
show(fig, "control_fig4_snapshots.png")
"""),
    md(r"""
## Figs. 5 and 6: load position error and configuration errors

$\Psi_R = \tfrac12 \mathrm{tr}(I - R_c^T R)$ and $\Psi_q = 1 - q_c \cdot q$ against the
controller's commands (solid, as in the paper) and against the reference's $R_d$, $q_d$ from
the flatness map (dashed).  Both start near their maximum 2 (178 deg) and are rejected; the
load position error decays to below a millimetre.
"""),
    code("""
fig = plotting.error_plots(sim, ref_samples, commanded={"t": sim.t, "Psi_R": monitor["Psi_R"],
                                                        "Psi_q": monitor["Psi_q"]},
                           title="Figs. 5-6: load position error, Psi_R and Psi_q "
                                 "(nominal command derivatives)")
for ax in fig.axes:
    for e in sim.events:
        ax.axvline(e.time, color="0.6", lw=0.6, ls=":")
show(fig, "control_fig5_fig6_errors.png")
print(f"final |e_x| = {errors['ex_norm'][-1] * 1e3:.3f} mm, Psi_R = {monitor['Psi_R'][-1]:.2e}, "
      f"Psi_q = {monitor['Psi_q'][-1]:.2e}")
"""),
    md(r"""
The paper attributes the double peaks of $\Psi_R$ and $\Psi_q$ to the nominal command
derivatives.  With the derivatives of the commands computed, the errors after the transient
are orders of magnitude smaller (log scale):
"""),
    code("""
fig = Figure(figsize=(11, 4.5), layout="constrained")
axs = fig.subplots(1, 3, sharex=True)
for deriv, c in (("nominal", "tab:red"), ("computed", "tab:blue")):
    s_, m_ = runs[deriv]
    e_ = plotting.tracking_errors(s_, fm.at(reference, s_.t))
    axs[0].semilogy(s_.t, np.maximum(e_["ex_norm"], 1e-9), color=c, label=deriv)
    axs[1].semilogy(s_.t, np.maximum(m_["Psi_R"], 1e-14), color=c, label=deriv)
    axs[2].semilogy(s_.t, np.maximum(m_["Psi_q"], 1e-14), color=c, label=deriv)
for a, lab in zip(axs, ("load position error (m)", "$\\Psi_R(R, R_c)$",
                        "$\\Psi_q(q, q_c)$")):
    a.set_ylabel(lab); a.set_xlabel("t (s)"); a.grid(alpha=0.3, which="both"); a.legend()
fig.suptitle("flip recovery: nominal against computed command derivatives")
show(fig, "control_flip_derivatives.png")
"""),
    md(r"""
## Verifying a planned aggressive trajectory with a wrong load mass

The minimum-time plan of the built-in `aggressive` mission rides the reserved thrust bounds,
the tilt and cable-angle limits.  `slung.verify.verify_result` flies it in closed loop
with the hybrid controller on a vehicle whose load is 20 % heavier than the planner and the
controller assume (`load_mass_error=0.2`), with thrust saturation at the mission's limits.
The controller has no integral action, so a heavier load leaves a tracking error; the tolerance
on the load position error here is 0.2 m (`max_error`, our choice for this demonstration).
"""),
    code("""
from slung.verify import VerifyOptions, verify_result
from planner.api import plan
from slung.io.examples import load_example

plan_result = plan(load_example("aggressive"))
print(f"planned {plan_result.mission.name}: {plan_result.duration:.3f} s ({plan_result.status})")
report = verify_result(plan_result, VerifyOptions(load_mass_error=0.2, max_error=0.2))
print(report.to_text())
nominal = verify_result(plan_result, VerifyOptions(max_error=0.2))
print(f"nominal load mass: max error {nominal.metrics['load_error_max'] * 1e3:.1f} mm; "
      f"+20 %: {report.metrics['load_error_max'] * 1e3:.1f} mm")

from slung.viz import tracking_error_figure

show(tracking_error_figure(report), "control_verify_aggressive.png")
"""),
    code("""
lim = plotting.normalize_limits(plan_result.mission.limits)
planned = plan_result.samples()
fig = Figure(figsize=(12, 8), layout="constrained")
axs = fig.subplots(2, 2)
for rep, lab, c in ((nominal, "nominal $m_L$", "tab:blue"), (report, "$m_L$ + 20 %", "tab:red")):
    flown = plotting.samples_from_simulation(rep.simulation)
    axs[0, 0].plot(rep.t, rep.load_error * 1e3, color=c, label=lab)
    axs[0, 1].plot(flown["t"], flown["f"], color=c, lw=0.9, label=f"thrust, {lab}")
    axs[1, 0].plot(flown["t"], flown["tension"], color=c, lw=0.9, label=f"tension, {lab}")
    axs[1, 1].semilogy(rep.t, np.maximum(rep.monitor["Psi_R"], 1e-12), color=c, lw=0.9,
                       label=f"$\\\\Psi_R$, {lab}")
axs[0, 1].plot(planned["t"], planned["f"], "k--", lw=1, label="planned thrust")
axs[0, 1].axhline(lim["thrust_max"], color="crimson", ls="--", lw=1, label="thrust_max")
axs[0, 1].axhline(lim["thrust_upper"], color="darkorange", ls=":", lw=1, label="reserved bound")
axs[1, 0].plot(planned["t"], planned["tension"], "k--", lw=1, label="planned tension")
axs[0, 0].set_ylabel("load position error (mm)")
axs[0, 1].set_ylabel("thrust (N)")
axs[1, 0].set_ylabel("tension (N)")
axs[1, 1].set_ylabel("$\\\\Psi_R$ (against $R_c$)")
for a in axs.ravel():
    a.set_xlabel("t (s)"); a.grid(alpha=0.3); a.legend(fontsize="x-small")
fig.suptitle(f"aggressive plan ({plan_result.duration:.2f} s) flown in closed loop: "
             f"{report.status} with +20 % load mass")
show(fig, "control_verify_compare.png")
"""),
]


def build(name: str, cells: list) -> str:
    nb = new_notebook(cells=cells, metadata={
        "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
        "language_info": {"name": "python"},
    })
    path = os.path.join(HERE, name)
    nbformat.validate(nb)
    with open(path, "w", encoding="utf-8") as fh:
        nbformat.write(nb, fh)
    return path


NOTEBOOKS = {"01_flatness_fig3.ipynb": NB01, "02_planning.ipynb": NB02,
             "03_control.ipynb": NB03}


def main() -> None:
    for name, cells in NOTEBOOKS.items():
        print(build(name, cells))


if __name__ == "__main__":
    main()
