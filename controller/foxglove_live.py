"""`wristctl foxglove`: serve the live session to Foxglove over its WebSocket protocol (foxglove-sdk).

The same channels as a recording (`controller.recorder.Session`): every wire key with its JSON
Schema, the 3D scene, the frames, the log and the joint limits, advertised at start so that a
layout finds them before the first message. Foxglove connects with "Open connection" ->
"Foxglove WebSocket" -> ``ws://127.0.0.1:8765``. The server binds to loopback unless told otherwise.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
from collections.abc import Sequence
from typing import Any

from wristctl.config import WristctlError
from wristctl.controller import options
from wristctl.controller.record import KEYS, Tap
from wristctl.controller.recorder import Session, encoded, local_answer
from wristctl.controller.signals import stop_on_signals
from wristctl.scenarios import schemas
from wristctl.scenarios.recording import schema_title, topic
from wristctl.scenarios.scene import SceneGeometry

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765


class LiveServer:
    """A Foxglove WebSocket server fed from the zenoh session of `prefix` at `connect`; `close` stops both."""

    def __init__(
        self,
        connect: Sequence[str],
        prefix: str,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        scene_rate_hz: float = 50.0,
    ) -> None:
        import foxglove

        self.prefix = prefix
        self.context = foxglove.Context()
        self.channels: dict[str, Any] = {}
        for name in (*KEYS, *schemas.DERIVED):
            self.channels[name] = foxglove.Channel(
                topic(prefix, name),
                schema=schemas.by_title(schema_title(name)),
                message_encoding="json",
                context=self.context,
            )
        self.session = Session(SceneGeometry.from_answer(local_answer()), scene_rate_hz)
        self.sent: dict[str, int] = dict.fromkeys(self.channels, 0)
        try:
            self.server = foxglove.start_server(name=f"wristctl {prefix}", host=host, port=port, context=self.context)
        except Exception as e:  # the port is taken, or the address is not ours
            raise WristctlError(f"foxglove: cannot serve on {host}:{port}: {e}") from None
        self._configured = False
        try:
            self.tap = Tap(connect, prefix, self._feed)
        except ConnectionError as e:
            self.server.stop()
            raise WristctlError(f"foxglove: {e}") from None

    @property
    def port(self) -> int:
        return int(self.server.port)

    def _feed(self, name: str, payload: bytes, received_ns: int) -> None:
        for o in self.session.feed(name, payload, received_ns):
            self.channels[o.name].log(encoded(o), log_time=o.log_time)
            self.sent[o.name] += 1

    def configure(self, timeout: float = 1.0) -> bool:
        """Ask the controller for its geometry once more, until it has answered; True once it has."""
        if not self._configured:
            answer = self.tap.query_config(timeout)
            if answer is not None:
                self._configured = True
                self.tap.call(lambda: self.session.set_geometry(SceneGeometry.from_answer(answer)))
        return self._configured

    def close(self) -> None:
        self.tap.close()
        self.server.stop()


def cmd_foxglove(args: argparse.Namespace) -> int:
    from wristctl.config import load_config

    prefix = args.prefix or load_config().controller.zenoh.prefix
    stop = threading.Event()
    stop_on_signals(stop)
    srv = LiveServer([args.connect], prefix, args.host, args.port, args.scene_rate)
    try:
        print(
            f"serving {prefix}/* from {args.connect} to Foxglove at ws://{args.host}:{srv.port} (Ctrl-C stops)",
            flush=True,
        )
        while not stop.is_set():
            stop.wait(0.5 if srv.configure() else 2.0)
    finally:
        srv.close()
    print(f"served {sum(srv.sent.values())} messages", flush=True)
    return 0


def add_parser(sub: Any) -> None:
    fx = sub.add_parser("foxglove", help="serve the live session to Foxglove (WebSocket, loopback by default)")
    fx.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help=f"WebSocket port (default {DEFAULT_PORT}; 0: any free)"
    )
    fx.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, loopback only)")
    options.add_connect(fx)
    options.add_prefix(fx)
    fx.add_argument("--scene-rate", type=float, default=50.0, metavar="HZ", help="rate of the 3D scene (default 50)")
    fx.set_defaults(func=cmd_foxglove)


def layout(prefix: str = "wrist") -> str:
    """The shipped Foxglove layout (``config/foxglove-layout.json``), built with foxglove-sdk's layout model.

    The 3D view of the scene (frames base and tip), theta and phi commanded (setpoint_cp, the goal after
    saturation, and servo_cp as sent) against measured (measured_cp) in degrees, q1 and q2 measured and
    set against the joint limits, and the log.
    """
    import foxglove.layouts as fl

    def t(name: str) -> str:
        return topic(prefix, name)

    def angle(field: str) -> fl.PlotPanel:
        return fl.PlotPanel(
            title=f"{field} (deg): commanded vs measured",
            config=fl.PlotConfig(
                paths=[
                    fl.PlotSeries(
                        value=f"{t('setpoint_cp')}.{field}.@degrees", label=f"{field} commanded (goal)", color="#1f77b4"
                    ),
                    fl.PlotSeries(
                        value=f"{t('servo_cp')}.{field}.@degrees",
                        label=f"{field} sent (servo_cp)",
                        color="#9ecae1",
                        line_style="dashed",
                    ),
                    fl.PlotSeries(
                        value=f"{t('measured_cp')}.{field}.@degrees", label=f"{field} measured", color="#d62728"
                    ),
                ],
                show_legend=True,
                legend_display="top",
            ),
        )

    joints = fl.PlotPanel(
        title="q (mm) against the joint limits",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{t('measured_js')}.position[0]", label="q1 measured", color="#d62728"),
                fl.PlotSeries(value=f"{t('measured_js')}.position[1]", label="q2 measured", color="#2ca02c"),
                fl.PlotSeries(
                    value=f"{t('setpoint_js')}.position[0]", label="q1 setpoint", color="#ff9896", line_style="dashed"
                ),
                fl.PlotSeries(
                    value=f"{t('setpoint_js')}.position[1]", label="q2 setpoint", color="#98df8a", line_style="dashed"
                ),
                fl.PlotSeries(
                    value=f"{t('joint_limits')}.upper[0]", label="+limit", color="#7f7f7f", line_style="dotted"
                ),
                fl.PlotSeries(
                    value=f"{t('joint_limits')}.lower[0]", label="-limit", color="#7f7f7f", line_style="dotted"
                ),
            ],
            show_legend=True,
            legend_display="top",
        ),
    )
    three_d = fl.ThreeDeePanel(
        title="wrist (mm)",
        config=fl.ThreeDeeConfig(
            follow_tf="base",
            fixed_frame="base",
            follow_mode="follow-none",
            camera_state=fl.ThreeDeeCameraState(
                distance=40.0, perspective=True, phi=60.0, theta_offset=45.0, target=(0.0, 0.0, 6.0)
            ),
            topics={t("scene"): fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        ),
    )
    logs = fl.LogPanel(title="states and errors", config=fl.LogConfig(topic_to_render=t("log")))
    content = fl.SplitContainer(
        direction="row",
        items=[
            fl.SplitItem(
                proportion=1,
                content=fl.SplitContainer(
                    direction="column",
                    items=[fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=1, content=logs)],
                ),
            ),
            fl.SplitItem(
                proportion=1,
                content=fl.SplitContainer(
                    direction="column",
                    items=[
                        fl.SplitItem(content=angle("theta")),
                        fl.SplitItem(content=angle("phi")),
                        fl.SplitItem(content=joints),
                    ],
                ),
            ),
        ],
    )
    return json.dumps(json.loads(fl.Layout(content=content).to_json()), indent=2) + "\n"
