"""Plots and scene export for docking problems: top-down and side views, cost heat maps, GLB.

Everything here runs on the host: robot poses come from MuJoCo C (``mj_kinematics`` on
``robot.model``), drawings from matplotlib ``Figure`` objects built without pyplot, so nothing
needs a display and no global figure state is kept (the Agg canvas renders them). Every plotting
function returns its ``Figure`` and also saves it when ``path`` is given; in a notebook the
returned figure displays itself. Only :func:`docking_heatmap` runs the solver's compiled
objective (``motojax.evaluate``) once.

    fig = viz.plot_topdown(robot, scene, result, path="docking.png")   # path with its time
    fig = viz.plot_side(robot, result, scene, along_path=4)            # arm at 4 waypoints
    fig = viz.plot_docking(robot, scene, result, path="both.png")      # the two side by side
    fig, heat = viz.docking_heatmap(robot, scene, problem)   # heat.cost: (ny, nx)
    viz.export_glb(robot, procedural_scene, result.q, "docking.glb")
"""

from motojax.viz._common import MAX_PLOT_POINTS, Pose, robot_pose
from motojax.viz.export import export_glb
from motojax.viz.heatmap import HeatMap, docking_heatmap, heatmap_values
from motojax.viz.plots import plot_docking, plot_side, plot_topdown

__all__ = [
    "MAX_PLOT_POINTS",
    "HeatMap",
    "Pose",
    "docking_heatmap",
    "export_glb",
    "heatmap_values",
    "plot_docking",
    "plot_side",
    "plot_topdown",
    "robot_pose",
]
