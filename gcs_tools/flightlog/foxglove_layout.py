"""The Foxglove layout shipped in ``docs/foxglove/marscoax.json`` (docs/logging.md), built with
foxglove-sdk's layout types so the file is always one Foxglove can import.

    python -m gcs_tools.flightlog.foxglove_layout > docs/foxglove/marscoax.json

Panels: a 3-D view following ``base_link`` (the airframe and waypoints of ``/scene``, the flown
pose, the reference trail, the planned path), plots of the per-axis tracking error, the attitude
and the inputs u1..u4, the disturbance estimates, the navigation estimate's height beside the
truth's with the terrain state (``/estimator``, on flights flown on the estimate), and a
raw-messages panel on the ground link's HEARTBEAT. The same layout works on the live stream
(``--foxglove``) and on a recorded ``.mcap``: both carry the same topic names.
``tests/unit/test_foxglove_layout.py`` keeps the file equal to this builder and its topics
present in a real log.
"""

from __future__ import annotations

import json
import sys


def _series(topic: str, fields: list[tuple[str, str]]) -> list:
    import foxglove.layouts as fl

    return [fl.PlotSeries(value=f"{topic}.{f}", label=label) for f, label in fields]


def build_layout() -> dict:
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(title="vehicle", config=fl.ThreeDeeConfig(
        follow_tf="base_link",
        topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                "/pose": fl.BaseRendererPoseTopicSettings(visible=True),
                "/reference_path": fl.BaseRendererPosesTopicSettings(visible=True),
                "/planned_path": fl.BaseRendererPosesTopicSettings(visible=True)}))
    tracking = fl.PlotPanel(title="tracking error [m, rad]", config=fl.PlotConfig(paths=_series(
        "/controller", [("e_x1", "e_x"), ("e_y1", "e_y"), ("e_z1", "e_z"), ("e_psi1", "e_psi")])))
    attitude = fl.PlotPanel(title="attitude [rad]", config=fl.PlotConfig(paths=_series(
        "/controller", [("phi_rad", "phi"), ("theta_rad", "theta"), ("psi_rad", "psi"),
                        ("phi_des_rad", "phi_des"), ("theta_des_rad", "theta_des")])))
    inputs = fl.PlotPanel(title="inputs u1..u4", config=fl.PlotConfig(paths=_series(
        "/controller", [("u1", "u1 [m/s^2]"), ("u2", "u2"), ("u3", "u3"), ("u4", "u4")])))
    observers = fl.PlotPanel(title="disturbance estimates (FESO)", config=fl.PlotConfig(paths=_series(
        "/controller", [("px5_hat", "x"), ("py5_hat", "y"), ("z3_hat", "z")])))
    # flown on the estimate (or --nav-monitor): the height as estimated and as true, the terrain
    # state under the laser and the laser's innovation (design §10); empty on truth-fed flights
    navigation = fl.PlotPanel(title="navigation: height [m]", config=fl.PlotConfig(paths=_series(
        "/estimator", [("truth_z_m", "z truth"), ("est_z_m", "z estimate"), ("terrain_m", "terrain"),
                       ("innov_hgt_m", "laser innovation")])))
    raw = fl.RawMessagesPanel(title="ground link", config=fl.RawMessagesConfig(
        topic_path="/mavlink/gcs/tx/HEARTBEAT"))
    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=tracking), fl.SplitItem(content=attitude), fl.SplitItem(content=inputs),
        fl.SplitItem(content=observers), fl.SplitItem(content=navigation)])
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=plots), fl.SplitItem(proportion=1, content=raw)])
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=2, content=right)]))
    return json.loads(layout.to_json())


LAYOUT_TOPICS_3D = ("/scene", "/pose", "/tf", "/reference_path", "/planned_path")  # /tf: base_link
LAYOUT_TOPICS = LAYOUT_TOPICS_3D + ("/controller", "/mavlink/gcs/tx/HEARTBEAT")


def main() -> int:
    json.dump(build_layout(), sys.stdout, indent=2, sort_keys=True)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
