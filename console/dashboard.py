"""The operator dashboard: a second viser server, bound to 127.0.0.1 by default.

Every browser tab gets its own panel (`OperatorPanel`, built on the tab's
`client.gui`), but all panels show one shared state: the form values live in
`Dashboard.form` and are copied to every other panel when one changes, and run
state is read from the one session at 10 Hz. Run-control buttons forward to the
session's own state machine; what it does not allow now is disabled, and a
click that arrives late (the browser throttles events to one per 50 ms) gets
the session's reason back instead of doing something twice.

When the dashboard is bound beyond the loopback address, a tab sees only an
access-token field until it has entered the token printed in the terminal.
"""
from __future__ import annotations

import contextlib
import hmac
import io
import json
import math
import threading
import time
import traceback
from collections import deque
from dataclasses import fields
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
import viser.uplot as uplot

from rig.config import CableGeometry, ControllerGains

if TYPE_CHECKING:
    from console.server import Console

REFRESH_HZ = 10.0
# Notifications default to the top-left corner, over the tabs of the wide panel: move them.
NOTIFICATION_STYLE = """<style>
.mantine-Notifications-root { top: auto !important; left: auto !important; bottom: 16px !important;
  right: 16px !important; transform: none !important; }
</style>"""
PLOT_EVERY = 2  # live plots at REFRESH_HZ / PLOT_EVERY
PLOT_WINDOW_S = 10.0
PLOT_POINTS = 500
GAIN_CONDITIONS = ("DF", "DFF", "IF")

# The participant form: key -> (label, kind, default). Keys are ParticipantInfo's fields.
FORM_FIELDS: dict[str, tuple[str, str, Any]] = {
    "id": ("Pseudonymous ID", "text", ""),
    "number": ("Participant number", "int", 1),
    "sex": ("Sex", "sex", "female"),
    "age_years": ("Age (years)", "float", 30.0),
    "height_m": ("Height (m)", "float", 1.70),
    "body_mass_kg": ("Body mass (kg)", "float", 65.0),
    "a_m": ("Guide tip a (m)", "float", CableGeometry().a_m),
    "b_m": ("Tether b (m)", "float", CableGeometry().b_m),
    "phi_deg": ("Guide angle phi (deg)", "float", round(math.degrees(CableGeometry().phi_rad), 1)),
}
ACTIONS = ("pause", "resume", "skip", "skip_rest", "abort", "accept_calibration", "redo_calibration")
ACTION_LABELS = {
    "pause": "Pause", "resume": "Resume", "skip": "Skip trial", "skip_rest": "Skip rest", "abort": "Abort",
    "accept_calibration": "Accept calibration", "redo_calibration": "Redo calibration",
}


def _state_name(session: Any) -> str:
    state = getattr(session, "state", "idle")
    return str(getattr(state, "value", state)).lower()


def _default_gains() -> dict[str, ControllerGains]:
    try:
        from rig.controllers import DEFAULT_GAINS
    except ImportError:
        return {c: ControllerGains() for c in GAIN_CONDITIONS}
    return {c: DEFAULT_GAINS.get(c, ControllerGains()) for c in GAIN_CONDITIONS}


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else f"{v:.4g}"
    if v is None:
        return "-"
    return str(v)


def _decimate(snap: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    size = len(snap.get("t_s", ()))
    if size <= n:
        return snap
    idx = np.linspace(0, size - 1, n).astype(int)
    return {k: np.asarray(v)[idx] for k, v in snap.items()}


def participant_problems(form: dict[str, Any]) -> tuple[Any, dict[str, str], list[str]]:
    """Build a ParticipantInfo from the form: (info or None, problems by field, other problems)."""
    from console.session import ParticipantInfo

    values = {k: form[k] for k in FORM_FIELDS}
    values["id"] = str(values["id"]).strip()
    try:
        values["number"] = int(values["number"]) if values["number"] is not None else None
    except (TypeError, ValueError):
        pass
    try:
        return ParticipantInfo(**values), {}, []
    except Exception as e:  # ParticipantInfo's messages name the field
        problems = list(getattr(e, "problems", None) or [str(e)])
    by_field: dict[str, str] = {}
    other: list[str] = []
    for msg in problems:
        key = next((k for k in sorted(FORM_FIELDS, key=len, reverse=True) if k in msg), None)
        if key is None:
            other.append(msg)
        else:
            by_field[key] = (by_field[key] + "; " if key in by_field else "") + msg
    return None, by_field, other


class OperatorPanel:
    """One browser tab's controls. All handles are per-client; `Dashboard` keeps them in step."""

    def __init__(self, dash: Dashboard, client: viser.ClientHandle) -> None:
        self.dash, self.client, self.gui = dash, client, client.gui
        self.unlocked = dash.token is None
        self.h: dict[str, Any] = {}
        self.field_msgs: dict[str, Any] = {}
        self.buttons: dict[str, Any] = {}
        self._shown: dict[str, Any] = {}  # last pushed props, to send only changes
        self._modal: Any = None
        self.built = False
        self.gui.configure_theme(control_width="large", show_logo=False, show_share_button=False)
        if self.unlocked:
            self.build()
        else:
            self._build_lock()

    # --- access token ---------------------------------------------------------------------
    def _build_lock(self) -> None:
        self.gui.add_html(NOTIFICATION_STYLE)
        self.gui.add_markdown("**exoconsole operator dashboard**\n\nThis dashboard is reachable from other "
                              "machines. Enter the access token printed in the terminal that started it.")
        token_in = self.gui.add_text("Access token", initial_value="")
        msg = self.gui.add_markdown("")
        unlock = self.gui.add_button("Unlock")

        def _try(_: Any) -> None:
            if self.unlocked:
                return
            if hmac.compare_digest(str(token_in.value).strip().encode(), str(self.dash.token).encode()):
                self.unlocked = True
                self.gui.reset()
                self.gui.configure_theme(control_width="large", show_logo=False, show_share_button=False)
                self.build()
            else:
                msg.content = "Wrong token."

        unlock.on_click(_try)

    # --- building -------------------------------------------------------------------------
    def build(self) -> None:
        d, gui = self.dash, self.gui
        gui.set_panel_label("exoconsole")
        gui.add_html(NOTIFICATION_STYLE)
        self.buttons["estop"] = gui.add_button("EMERGENCY STOP", color="red", icon=viser.Icon.HAND_STOP,
                                               hint="Stops the motor at once (always available)")
        self.buttons["estop"].on_click(lambda e: self._estop())
        self.status_md = gui.add_markdown("")
        self.buttons["start"] = gui.add_button("Start session", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.buttons["start"].on_click(lambda e: self._start())
        for name in ACTIONS:
            b = gui.add_button(ACTION_LABELS[name], visible=name not in ("accept_calibration", "redo_calibration"))
            b.on_click(lambda e, n=name: self._action(n))
            self.buttons[name] = b
        tabs = gui.add_tab_group()
        with tabs.add_tab("Participant", viser.Icon.USER):
            self._build_form()
        with tabs.add_tab("Protocol", viser.Icon.LIST):
            self._build_protocol()
        with tabs.add_tab("Assistance", viser.Icon.ADJUSTMENTS):
            self._build_assistance()
        # The left column stays short enough not to scroll, so the e-stop never leaves the screen;
        # live plots, calibration review and the long tables get the rest of the window.
        gui.main_panel.dock_left()
        gui.main_panel.set_width(470)
        wide = gui.add_panel()
        with wide.add_tab("Live", viser.Icon.CHART_LINE):
            self.trial_md = gui.add_markdown("")
            self._build_live()
        with wide.add_tab("Calibration", viser.Icon.CHART_DOTS):
            self.cal_md = gui.add_markdown("No calibration yet: it runs as the session's first trial.")
            self.cal_img = gui.add_image(np.full((10, 10, 3), 255, np.uint8), format="png", visible=False)
            for name in ("accept_calibration", "redo_calibration"):
                b = gui.add_button(ACTION_LABELS[name], color="green" if name.startswith("accept") else None)
                b.on_click(lambda e, n=name: self._action(n))
                self.buttons[name + "_tab"] = b
        with wide.add_tab("Trials", viser.Icon.TABLE):
            gui.add_markdown("**Quick metrics** (latest first)")
            self.metrics_md = gui.add_markdown("Quick metrics appear here after each trial.")
            gui.add_markdown("**The expanded protocol**")
            self.protocol_table_md = gui.add_markdown("")
        with wide.add_tab("Rig", viser.Icon.PLUG):
            self.rig_md = gui.add_markdown("")
        wide.dock_right()
        wide.set_width(1000)
        self.built = True
        d.push_form_to(self)
        self.render_static()

    def _build_live(self) -> None:
        x = np.zeros(2)
        scale = {"x": {"time": False}}
        s_t: uplot.Series = {"label": "t (s)"}
        self.plot_angle = self.gui.add_uplot(
            (x, x, x), (s_t, {"label": "reference (deg)", "stroke": "#1c7ed6", "width": 2},
                        {"label": "measured (deg)", "stroke": "#f08c00", "width": 2}),
            title="Elevation angle", scales=scale, aspect=4.2)
        self.plot_force = self.gui.add_uplot(
            (x, x, x), (s_t, {"label": "reference (N)", "stroke": "#1c7ed6", "width": 2},
                        {"label": "measured (N)", "stroke": "#f08c00", "width": 2}),
            title="Cable force", scales=scale, aspect=4.2)
        self.plot_out = self.gui.add_uplot(
            (x, x, x), (s_t, {"label": "force command (N)", "stroke": "#2f9e44", "width": 2, "scale": "N"},
                        {"label": "speed command (m/s)", "stroke": "#ae3ec9", "width": 2, "scale": "mps"}),
            title="Controller output", aspect=4.2,
            scales={"x": {"time": False}, "N": {"auto": True}, "mps": {"auto": True}},
            axes=({}, {"scale": "N", "label": "N"}, {"scale": "mps", "side": 1, "label": "m/s", "grid": {"show": False}}))

    def _build_form(self) -> None:
        gui = self.gui
        for key, (label, kind, default) in FORM_FIELDS.items():
            if kind == "text":
                h = gui.add_text(label, initial_value=str(default))
            elif kind == "sex":
                h = gui.add_dropdown(label, ("female", "male"), initial_value=default)
            elif kind == "int":
                h = gui.add_number(label, initial_value=int(default), step=1)
            else:
                h = gui.add_number(label, initial_value=float(default), step=0.01 if key.endswith("_m") else 0.1)
            h.on_update(lambda e, k=key: self.dash.set_field(k, e.target.value, self))
            self.h[key] = h
            self.field_msgs[key] = gui.add_markdown("", visible=False)
        self.form_other_md = gui.add_markdown("", visible=False)

    def _build_protocol(self) -> None:
        gui = self.gui
        names = self.dash.protocol_names or ("(no protocols found)",)
        self.h["protocol"] = gui.add_dropdown("Protocol", names, initial_value=self.dash.form["protocol"] or names[0])
        self.h["protocol"].on_update(lambda e: self.dash.set_field("protocol", e.target.value, self))
        self.h["seed"] = gui.add_text("Seed (blank = from number)", initial_value="")
        self.h["seed"].on_update(lambda e: self.dash.set_field("seed", e.target.value, self))
        self.h["conditions"] = gui.add_text("Conditions, in order (blank = the protocol's)", initial_value="")
        self.h["conditions"].on_update(lambda e: self.dash.set_field("conditions", e.target.value, self))
        self.protocol_md = gui.add_markdown("")

    def _build_assistance(self) -> None:
        gui = self.gui
        self.h["assistance_pct"] = gui.add_slider("Assistance (%)", min=0, max=100, step=1, initial_value=75)
        self.h["assistance_pct"].on_update(lambda e: self.dash.set_field("assistance_pct", e.target.value, self))
        self.buttons["apply_assistance"] = gui.add_button("Apply assistance to the running session")
        self.buttons["apply_assistance"].on_click(lambda e: self._apply_assistance())
        gui.add_markdown("**Controller gains per condition**")
        self.h["gains_condition"] = gui.add_dropdown("Condition", GAIN_CONDITIONS, initial_value="DF")
        self.h["gains_condition"].on_update(lambda e: self.dash.set_field("gains_condition", e.target.value, self))
        for g in ("p", "i", "k_s_m"):
            label = {"p": "P", "i": "I", "k_s_m": "K_s (m/rad, IF)"}[g]
            self.h["gain_" + g] = gui.add_number(label, initial_value=0.0, step=0.001)
            self.h["gain_" + g].on_update(lambda e, gg=g: self.dash.set_field("gain_" + gg, e.target.value, self))
        self.buttons["apply_gains"] = gui.add_button("Apply gains")
        self.buttons["apply_gains"].on_click(lambda e: self._apply_gains())
        self.gains_md = gui.add_markdown("")
        gui.add_markdown("**Participant screen**")
        self.h["view_mode"] = gui.add_dropdown("Shows", ("trace", "avatar"), initial_value="trace")
        self.h["view_mode"].on_update(lambda e: self.dash.set_field("view_mode", e.target.value, self))

    # --- pushing state --------------------------------------------------------------------
    def set_prop(self, key: str, handle: Any, prop: str, value: Any) -> None:
        """Set a handle's property only when it changed (each set is a message to the browser)."""
        k = f"{key}.{prop}"
        if self._shown.get(k, object()) != value:
            self._shown[k] = value
            setattr(handle, prop, value)

    def render_static(self) -> None:
        """Form messages and the protocol preview (they change when the form does)."""
        if not self.built:
            return
        d = self.dash
        for key, md in self.field_msgs.items():
            msg = d.field_problems.get(key, "")
            self.set_prop("msg_" + key, md, "content", f"<span style='color:#e03131'>⚠ {msg}</span>" if msg else "")
            self.set_prop("msg_" + key, md, "visible", bool(msg))
        other = "; ".join(d.other_problems)
        self.set_prop("form_other", self.form_other_md, "content", f"<span style='color:#e03131'>⚠ {other}</span>" if other else "")
        self.set_prop("form_other", self.form_other_md, "visible", bool(other))
        summary, _, table = d.protocol_text.partition("\n| # |")
        self.set_prop("protocol_md", self.protocol_md, "content", summary)
        self.set_prop("protocol_table_md", self.protocol_table_md, "content", "| # |" + table if table else "-")
        self.set_prop("gains_md", self.gains_md, "content", d.gains_text())

    def refresh(self, st: dict[str, Any]) -> None:
        if not self.built:
            return
        self.set_prop("status", self.status_md, "content", st["status_md"])
        self.set_prop("trial_md", self.trial_md, "content", st["trial_md"])
        running = st["running"]
        allowed = st["allowed"]
        self.set_prop("start", self.buttons["start"], "disabled", running)
        for name in ACTIONS:
            self.set_prop(name, self.buttons[name], "disabled", name not in allowed)
        for name in ("accept_calibration", "redo_calibration"):
            self.set_prop(name + "_v", self.buttons[name], "visible", name in allowed)
            self.set_prop(name + "_tab", self.buttons[name + "_tab"], "disabled", name not in allowed)
        self.set_prop("apply_assistance", self.buttons["apply_assistance"], "disabled", not running)
        for key in FORM_FIELDS:
            self.set_prop("dis_" + key, self.h[key], "disabled", running)
        for key in ("protocol", "seed", "conditions"):
            self.set_prop("dis_" + key, self.h[key], "disabled", running)
        self.set_prop("rig_md", self.rig_md, "content", st["rig_md"])
        self.set_prop("metrics_md", self.metrics_md, "content", st["metrics_md"])
        self.set_prop("cal_md", self.cal_md, "content", st["cal_md"])
        if st["cal_image"] is not None and self._shown.get("cal_image_id") != id(st["cal_image"]):
            self._shown["cal_image_id"] = id(st["cal_image"])
            self.cal_img.image = st["cal_image"]
            self.cal_img.visible = True
        if st.get("plots") is not None:
            p = st["plots"]
            self.plot_angle.data = (p["x"], p["angle_ref_deg"], p["angle_deg"])
            self.plot_force.data = (p["x"], p["force_ref_n"], p["force_n"])
            self.plot_out.data = (p["x"], p["command_force_n"], p["command_speed_m_s"])

    # --- actions --------------------------------------------------------------------------
    def notify(self, title: str, body: str, color: str = "red") -> None:
        try:
            self.client.add_notification(title, body, auto_close_seconds=6.0, color=color)
        except Exception:
            pass

    def _estop(self) -> None:
        msg = self.dash.console.estop("operator")
        self.dash.log(f"EMERGENCY STOP ({msg})")
        self.notify("Emergency stop", msg)

    def _start(self) -> None:
        problem = self.dash.start_session()
        if problem:
            self.notify("Cannot start", problem)

    def _action(self, name: str) -> None:
        problem = self.dash.session_action(name)
        if problem:
            self.notify(f"{ACTION_LABELS[name]}: not applicable now", problem, color="yellow")

    def _apply_assistance(self) -> None:
        pct = float(self.dash.form["assistance_pct"])
        self.confirm("Change assistance during the run?",
                     f"Set assistance to **{pct:.0f} %** now. The change is logged in the archive.",
                     lambda: self.dash.apply_assistance(pct, self))

    def _apply_gains(self) -> None:
        cond = self.dash.form["gains_condition"]
        if not self.dash.console.session_running():
            problem = self.dash.store_gains()
            if problem:
                self.notify("Gains", problem)
            return
        self.confirm(f"Change {cond} gains during the run?",
                     "The new gains apply from now on and are logged in the archive.",
                     lambda: self.dash.apply_gains(self))

    def confirm(self, title: str, text: str, on_yes: Any) -> None:
        if self._modal is not None:  # one question at a time; a second click is the same request
            return
        with self.gui.add_modal(title) as modal:
            self._modal = modal
            self.gui.add_markdown(text)
            yes = self.gui.add_button("Confirm", color="green")
            no = self.gui.add_button("Cancel")

        def _close() -> bool:
            if self._modal is None:
                return False
            self._modal = None
            modal.close()
            return True

        yes.on_click(lambda e: _close() and on_yes())
        no.on_click(lambda e: _close())


class Dashboard:
    """The operator server, its shared form state and the refresh loop."""

    def __init__(self, console: Console, host: str = "127.0.0.1", port: int = 8081, token: str | None = None) -> None:
        self.console = console
        self.token = token
        self._lock = threading.RLock()
        self.panels: dict[int, OperatorPanel] = {}
        self.protocol_names = self._list_protocols()
        self.form: dict[str, Any] = {k: v[2] for k, v in FORM_FIELDS.items()}
        self.form.update(protocol=self._default_protocol(), seed="", conditions="", assistance_pct=75,
                         gains_condition="DF", view_mode="trace")
        self.gains: dict[str, ControllerGains] = _default_gains()
        self._load_gain_fields()
        self.field_problems: dict[str, str] = {}
        self.other_problems: list[str] = []
        self.participant: Any = None
        self.expanded: Any = None
        self.protocol_text = ""
        self.events: deque[str] = deque(maxlen=12)
        self._subscribed: Any = None
        self._metrics_rows: list[tuple[int, str, dict[str, Any]]] = []
        self._last_metrics: Any = None
        self._cal: dict[str, list[float]] = {"t_s": [], "angle_deg": [], "force_n": []}
        self._cal_fit: Any = None
        self._cal_shown = False  # the figure of the current sweep's fit is on screen
        self._cal_image: Any = None
        self._cal_text = "No calibration yet: it runs as the session's first trial."
        self._revalidate()
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner of its own; serve prints the URLs
            self.server = viser.ViserServer(host=host, port=port, label="exoconsole operator", verbose=False)
        self.server.scene.world_axes.visible = False
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="dashboard", daemon=True)

    # --- set-up ---------------------------------------------------------------------------
    @staticmethod
    def _list_protocols() -> tuple[str, ...]:
        try:
            from protocols import list_protocols

            return tuple(e.name for e in list_protocols())
        except Exception:
            return ()

    def _default_protocol(self) -> str:
        for name in ("suit-study",):
            if name in self.protocol_names:
                return name
        return self.protocol_names[0] if self.protocol_names else ""

    def get_port(self) -> int:
        return self.server.get_port()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.server.stop()

    def _connect(self, client: viser.ClientHandle) -> None:
        names = self._list_protocols()  # a protocol file added since the start shows up on the next (re)load
        if names:
            self.protocol_names = names
        panel = OperatorPanel(self, client)
        with self._lock:
            self.panels[client.client_id] = panel

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self.panels.pop(client.client_id, None)

    def log(self, text: str) -> None:
        self.events.appendleft(f"{time.strftime('%H:%M:%S')} {text}")

    # --- the shared form ------------------------------------------------------------------
    def set_field(self, key: str, value: Any, origin: OperatorPanel | None) -> None:
        with self._lock:
            if self.form.get(key) == value:
                return
            if key in FORM_FIELDS or key in ("protocol", "seed", "conditions"):
                if self.console.session_running():  # inputs are disabled; a late event must not change them
                    self.push_form_to(origin) if origin else None
                    return
            self.form[key] = value
            if key == "gains_condition":
                self._load_gain_fields()
            if key == "view_mode":
                self.console.participant_view.set_mode(value)
            for panel in list(self.panels.values()):
                self.push_form_to(panel)
            self._revalidate()
            for panel in list(self.panels.values()):
                panel.render_static()

    def push_form_to(self, panel: OperatorPanel) -> None:
        for key, handle in panel.h.items():
            if key in self.form and handle.value != self.form[key]:
                try:
                    handle.value = self.form[key]
                except Exception:
                    pass

    def _load_gain_fields(self) -> None:
        g = self.gains.get(self.form["gains_condition"], ControllerGains())
        self.form.update(gain_p=float(g.p), gain_i=float(g.i), gain_k_s_m=float(g.k_s_m))

    def _gains_from_form(self) -> ControllerGains:
        cond = self.form["gains_condition"]
        old = self.gains.get(cond, ControllerGains())
        return ControllerGains(p=float(self.form["gain_p"]), i=float(self.form["gain_i"]),
                               k_s_m=float(self.form["gain_k_s_m"]), dff_reference_feedforward=old.dff_reference_feedforward)

    def gains_text(self) -> str:
        rows = ["| condition | P | I | K_s (m/rad) |", "|---|---|---|---|"]
        for c, g in self.gains.items():
            rows.append(f"| {c} | {g.p:g} | {g.i:g} | {g.k_s_m:g} |")
        return "\n".join(rows)

    def _revalidate(self) -> None:
        try:
            self.participant, self.field_problems, self.other_problems = participant_problems(self.form)
        except ImportError:
            self.participant, self.field_problems, self.other_problems = None, {}, ["the session module is not installed"]
        self.expanded, self.protocol_text = self._expand()

    def _expand(self) -> tuple[Any, str]:
        name = self.form["protocol"]
        if not name:
            return None, "No protocols found (built-ins missing, or EXOCONSOLE_PROTOCOLS empty)."
        try:
            from protocols import ProtocolError, load_protocol
        except ImportError as e:
            return None, f"Protocols unavailable: {e}"
        seed_text = str(self.form["seed"]).strip()
        cond_text = str(self.form["conditions"]).strip()
        try:
            seed = int(seed_text) if seed_text else None
        except ValueError:
            return None, f"⚠ Seed {seed_text!r}: accepted a whole number, or blank to derive it from the participant number"
        conditions = [c.strip() for c in cond_text.replace(";", ",").split(",") if c.strip()] or None
        number = self.form["number"]
        try:
            proto = load_protocol(name)
            ex = proto.expand(participant_number=int(number) if number is not None else None, seed=seed,
                              conditions=conditions)
        except ProtocolError as e:
            return None, "⚠ " + "<br>".join(getattr(e, "problems", None) or [str(e)])
        except (TypeError, ValueError) as e:
            return None, f"⚠ {e}"
        return ex, self._protocol_markdown(proto, ex)

    @staticmethod
    def _protocol_markdown(proto: Any, ex: Any) -> str:
        total = float(ex.total_duration_s)
        lines = [
            f"**{proto.name}** ({proto.kind}) — {proto.description}",
            "",
            f"**{len(ex.trials)} trials**, total **{int(total // 60)} min {total % 60:.0f} s**",
            "",
            f"Condition order: **{' → '.join(ex.condition_order) or '-'}** · seed **{ex.seed}**",
            "",
            "| # | block | kind | condition | start | duration |",
            "|---|---|---|---|---|---|",
        ]
        shown = ex.trials[:80]
        for t in shown:
            lines.append(f"| {t.index + 1} | {t.block} | {t.kind} | {t.condition or '-'} | {t.start_s:.0f} s | {t.duration_s:.1f} s |")
        if len(ex.trials) > len(shown):
            lines.append(f"| … | {len(ex.trials) - len(shown)} more | | | | |")
        return "\n".join(lines)

    # --- actions --------------------------------------------------------------------------
    def start_session(self) -> str | None:
        with self._lock:
            if self.console.session_running():
                return "a session is already running"
            self._revalidate()
            if self.participant is None:
                bad = [FORM_FIELDS[k][0] for k in self.field_problems] or ["participant"]
                return "fix the participant form first: " + ", ".join(bad)
            if self.expanded is None:
                return "pick a protocol that expands: " + self.protocol_text.replace("⚠ ", "")
            try:
                session = self.console.start_session(self.expanded, self.participant,
                                                     assistance=float(self.form["assistance_pct"]) / 100.0,
                                                     gains=dict(self.gains))
            except Exception as e:
                return f"{type(e).__name__}: {e}"
            self._metrics_rows.clear()
            self._last_metrics = None
            self._cal = {"t_s": [], "angle_deg": [], "force_n": []}
            self._cal_fit, self._cal_image, self._cal_shown = None, None, False
            self._cal_text = "Calibration not run yet in this session."
            self.log(f"session started: {self.expanded.protocol.name}, participant {self.participant.id}")
            try:
                session.subscribe(self._on_event)
            except Exception:
                pass
            return None

    def _on_event(self, event: dict[str, Any]) -> None:
        kind = str(event.get("type", "event"))
        detail = event.get("detail", {})
        if kind == "calibration_fit" and isinstance(detail, dict):  # the fit's arrays would flood the log
            detail = {k: detail[k] for k in ("ok", "accepted", "decision") if k in detail}
        text = json.dumps(detail, default=str)[:140] if detail else ""
        self.events.appendleft(f"{time.strftime('%H:%M:%S')} trial {event.get('trial_index', -1) + 1}: {kind} "
                               f"({event.get('source', '')}) {text}")

    def session_action(self, name: str) -> str | None:
        session = self.console.session
        if session is None or not self.console.session_running():
            return "no session is running"
        try:
            getattr(session, name)("operator")
        except Exception as e:  # ActionNotAllowed carries the reason
            return str(e) or type(e).__name__
        self.log(f"{ACTION_LABELS[name].lower()} by the operator")
        return None

    def apply_assistance(self, pct: float, panel: OperatorPanel) -> None:
        session = self.console.session
        if session is None or not self.console.session_running():
            panel.notify("Assistance", "no session is running; the value is used at start", "yellow")
            return
        try:
            session.set_assistance(pct / 100.0, "operator")
        except Exception as e:
            panel.notify("Assistance not changed", str(e))
            return
        self.log(f"assistance set to {pct:.0f} %")
        panel.notify("Assistance", f"set to {pct:.0f} %", "green")

    def store_gains(self) -> str | None:
        try:
            g = self._gains_from_form()
        except Exception as e:
            return str(e)
        with self._lock:
            self.gains[self.form["gains_condition"]] = g
            for p in list(self.panels.values()):
                p.render_static()
        return None

    def apply_gains(self, panel: OperatorPanel) -> None:
        cond = self.form["gains_condition"]
        try:
            g = self._gains_from_form()
            session = self.console.session
            if session is not None and self.console.session_running():
                session.set_gains(cond, g, "operator")
        except Exception as e:
            panel.notify("Gains not changed", str(e))
            return
        self.store_gains()
        self.log(f"{cond} gains set to P={g.p:g} I={g.i:g} K_s={g.k_s_m:g}")
        panel.notify("Gains", f"{cond}: P={g.p:g} I={g.i:g} K_s={g.k_s_m:g}", "green")

    # --- the refresh loop -----------------------------------------------------------------
    def _loop(self) -> None:
        tick = 0
        period = 1.0 / REFRESH_HZ
        while not self._stop.wait(period):
            tick += 1
            try:
                st = self._status(with_plots=tick % PLOT_EVERY == 0)
                with self._lock:
                    panels = list(self.panels.values())
                for p in panels:
                    try:
                        p.refresh(st)
                    except Exception as e:  # a tab closing mid-update; anything else is a bug to see
                        if p.client.client_id in self.panels:
                            self.log(f"refresh of tab {p.client.client_id} failed: {type(e).__name__}: {e}")
                            traceback.print_exc()
                self.server.flush()
            except Exception as e:
                self.log(f"dashboard refresh failed: {type(e).__name__}: {e}")

    def _status(self, with_plots: bool) -> dict[str, Any]:
        c = self.console
        session = c.session
        running = c.session_running()
        allowed: set[str] = set()
        state = "no session" if session is None else _state_name(session)
        lines = []
        if session is not None:
            if running:
                try:
                    allowed = set(session.allowed_actions())
                except Exception:
                    allowed = set()
            trial = getattr(session, "current_trial", None)
            lines.append(f"**State: {state.upper().replace('_', ' ')}**")
            if trial is not None and state in ("running", "paused", "reviewing_calibration"):
                n = len(self.expanded.trials) if self.expanded is not None else "?"
                trial_left_s = max(0.0, float(trial.duration_s) - float(getattr(session, "trial_time_s", 0.0)))
                total_left_s = float(getattr(session, "time_left_s", 0.0) or 0.0)
                lines.append(f"Trial **{trial.index + 1} / {n}**: {trial.kind} · block {trial.block} · "
                             f"condition {trial.condition or '-'} · **{trial_left_s:.0f} s** left in the trial, "
                             f"{int(total_left_s // 60)} min {total_left_s % 60:02.0f} s in the protocol")
            if state == "resting":
                lines.append(f"Rest: **{_fmt(getattr(session, 'rest_remaining_s', None))} s** left")
            lines.append(f"Archive: `{getattr(session, 'archive_path', '-')}`")
        else:
            lines.append("**No session yet.** Fill in the participant, pick a protocol, press Start.")
        if session is not None and getattr(session, "error", None):
            lines.append(f"<span style='color:#e03131'>⚠ {session.error}</span>")
        if c.last_error:
            lines.append(f"<span style='color:#e03131'>⚠ {c.last_error}</span>")
        plots = None
        if session is not None and (with_plots or self._calibrating(session)):
            try:
                snap = session.live.snapshot(PLOT_WINDOW_S)
            except Exception:
                snap = {}
            if len(snap.get("t_s", ())) >= 2:
                self._collect_calibration(session, snap)
                if with_plots:
                    s = _decimate(snap, PLOT_POINTS)
                    plots = {k: np.asarray(v, dtype=float) for k, v in s.items()}
                    plots["x"] = plots["t_s"] - plots["t_s"][-1]
        self._update_calibration(session)
        return {
            "running": running,
            "allowed": allowed,
            "status_md": "  \n".join(lines),
            "trial_md": lines[1] if len(lines) > 2 and lines[1].startswith(("Trial", "Rest")) else "",
            "rig_md": self._rig_markdown(session),
            "metrics_md": self._metrics_markdown(session),
            "cal_md": self._cal_text,
            "cal_image": self._cal_image,
            "plots": plots,
        }

    def _rig_markdown(self, session: Any) -> str:
        c = self.console
        rig = c.rig
        lines = [f"Rig: **{c.config.rig}**" + (f" on `{c.config.serial_port}`" if c.config.serial_port else "")]
        if rig is None:
            lines.append("Not connected: the rig is opened when a session starts.")
        else:
            try:
                ls = rig.link_stats()
                lines.append(f"Connected: **{'yes' if ls.connected else 'NO'}** · {ls.frames_per_s:.0f} frames/s · "
                             f"lost {ls.frames_lost} · CRC errors {ls.crc_errors} · RTT {ls.rtt_ms:.1f} ms · "
                             f"reconnects {ls.reconnects}")
            except Exception as e:
                lines.append(f"Link status unavailable: {e}")
        if session is not None:
            lines.append(f"Archive: `{getattr(session, 'archive_path', '-')}`")
        faults = [e for e in self.events if "fault" in e.lower() or "estop" in e.lower() or "stop" in e.lower()]
        lines.append("**Faults / stops:** " + ("  \n".join(faults[:4]) if faults else "none"))
        lines.append("**Recent events**  \n" + ("  \n".join(list(self.events)[:10]) or "-"))
        return "  \n".join(lines)

    def _metrics_markdown(self, session: Any) -> str:
        if session is None:
            return "Quick metrics appear here after each trial."
        m = getattr(session, "last_trial_metrics", None)
        if m and m is not self._last_metrics:
            self._last_metrics = m
            md = dict(m) if isinstance(m, dict) else {f.name: getattr(m, f.name) for f in fields(m)} if hasattr(m, "__dataclass_fields__") else {"value": m}
            idx = md.pop("trial_index", md.pop("index", len(self._metrics_rows)))
            kind = str(md.pop("kind", ""))
            self._metrics_rows.append((int(idx) if isinstance(idx, (int, float)) else len(self._metrics_rows), kind, md))
        if not self._metrics_rows:
            return "Quick metrics appear here after each trial."
        keys: list[str] = []
        for _, _, md in self._metrics_rows[-15:]:
            for k, v in md.items():
                if k not in keys and isinstance(v, (int, float, str)) and len(keys) < 7:
                    keys.append(k)
        rows = ["| trial | kind | " + " | ".join(keys) + " |", "|---|---|" + "---|" * len(keys)]
        for idx, kind, md in reversed(self._metrics_rows[-15:]):
            rows.append(f"| {idx + 1} | {kind} | " + " | ".join(_fmt(md.get(k)) for k in keys) + " |")
        return "\n".join(rows)

    # --- calibration ----------------------------------------------------------------------
    @staticmethod
    def _calibrating(session: Any) -> bool:
        trial = getattr(session, "current_trial", None)
        return trial is not None and trial.kind == "calibration" and _state_name(session) == "running"

    def _collect_calibration(self, session: Any, snap: dict[str, np.ndarray]) -> None:
        if not self._calibrating(session):
            return
        if self._cal_fit is not None and self._cal_fit is getattr(session, "calibration", None) and self._cal_shown:
            # a redo: the new sweep's figure shows only the new sweep
            self._cal = {"t_s": [], "angle_deg": [], "force_n": []}
            self._cal_shown = False
        t = np.asarray(snap["t_s"], dtype=float)
        last = self._cal["t_s"][-1] if self._cal["t_s"] else -math.inf
        new = t > last
        for k in ("t_s", "angle_deg", "force_n"):
            self._cal[k].extend(np.asarray(snap[k], dtype=float)[new].tolist())

    def _update_calibration(self, session: Any) -> None:
        if session is None:
            return
        fit = getattr(session, "calibration", None)
        if fit is None or fit is self._cal_fit:
            return
        self._cal_fit = fit
        self._cal_shown = True
        try:
            self._cal_image, self._cal_text = self._calibration_figure(fit)
        except Exception as e:
            self._cal_image, self._cal_text = None, f"Calibration figure failed: {type(e).__name__}: {e}"

    def _calibration_figure(self, fit: Any) -> tuple[np.ndarray, str]:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from rig.ga_model import fitted_force_n_array, ga_force_n_array, geometric_ga_model

        angle = np.asarray(self._cal["angle_deg"])
        force = np.asarray(self._cal["force_n"])
        grid_deg = np.linspace(5, 95, 181)
        fitted = fitted_force_n_array(np.radians(grid_deg), np.asarray(fit.params, dtype=float))
        geo = None
        if self.participant is not None:
            geo_cfg = geometric_ga_model(self.participant.anthropometrics(), self.participant.geometry())
            geo = ga_force_n_array(np.radians(grid_deg), geo_cfg)
        fig = Figure(figsize=(8.0, 6.4), dpi=90)  # no pyplot: this runs off the main thread
        canvas = FigureCanvasAgg(fig)
        ax, axr = fig.subplots(2, 1, height_ratios=(3, 1.3), sharex=True)
        if angle.size > 2:
            rising = np.gradient(angle) >= 0
            ax.plot(angle[rising], force[rising], ".", ms=2, color="#e8590c", label="measured, lifting")
            ax.plot(angle[~rising], force[~rising], ".", ms=2, color="#1c7ed6", label="measured, lowering")
            res = force - fitted_force_n_array(np.radians(angle), np.asarray(fit.params, dtype=float))
            axr.plot(angle, res, ".", ms=2, color="#495057")
        axr.axhline(0, color="k", lw=0.8)
        ax.plot(grid_deg, fitted, "-", lw=2.5, color="#2f9e44", label="fitted model")
        if geo is not None:
            ax.plot(grid_deg, geo, "--", lw=2, color="#862e9c", label="geometric estimate")
        ax.set_ylabel("cable force (N)")
        ax.set_ylim(0, max(50.0, float(np.nanmax(force)) * 1.15 if force.size else 150.0))
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        axr.set_xlabel("elevation angle (deg)")
        axr.set_ylabel("residual (N)")
        axr.grid(alpha=0.3)
        fig.tight_layout()
        canvas.draw()
        image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
        ok = bool(getattr(fit, "ok", False))
        problems = list(getattr(fit, "problems", []) or [])
        text = (f"**Calibration fit: {'OK' if ok else 'CHECK'}** · RMSE {_fmt(float(getattr(fit, 'rmse_n', float('nan'))))} N"
                + ("  \n⚠ " + "  \n⚠ ".join(problems) if problems else "")
                + ("  \nAccept to use the fitted model for the conditions, or redo the sweep." if ok else
                   "  \nThe fit failed its checks and cannot be accepted: redo the sweep, or skip it to carry on "
                   "with the geometric estimate."))
        return image, text
