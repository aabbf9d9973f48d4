"""The Rerun blueprint of `softtwin view` (files, live and served alike), and of `rerun-loader-softtwin`.

Left: the twin in 3D (translucent skinned mesh with markers, spline and bones inside it) over the shape
alone in the bending plane (markers of every source, spline, bones; no mesh). Both are framed on the
whole actuator over its bending range (`softtwin.view.framing`), the eye perpendicular to the bending
plane. Right: the camera with the overlays over the time series (sensors, marker error, stage times).

The CLI builds it here in code; `viewers/rerun/softtwin.rbl` is the same blueprint saved to a file for
the default profile (``python -m softtwin.view.blueprint viewers/rerun/softtwin.rbl``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import rerun.blueprint as rrb

from softtwin.profiles import load_profile
from softtwin.profiles.framing import Framing, bending_range, frame
from softtwin.profiles.profile import builtin_profiles

APP_ID = "softtwin"
DEFAULT_PROFILE = "bellows-finger"
VIEW_BACKGROUND = (28, 31, 38)  # the 3D views' solid background (a test finds the views by it)


def _profile(profile_or_name):
    """A profile object from itself, a built-in profile name or a built-in profile's robot id (live viewing
    knows only the robot); anything else (an old recording, an unknown robot) gets the default profile, so
    the view still opens framed."""
    if profile_or_name is not None and not isinstance(profile_or_name, str):
        return profile_or_name
    by_name = {}
    for builtin in builtin_profiles():
        p = load_profile(builtin)
        by_name[p.name], by_name[p.robot_id] = p, p
    return by_name.get(profile_or_name or DEFAULT_PROFILE) or by_name.get(DEFAULT_PROFILE) \
        or load_profile(DEFAULT_PROFILE)


def profile_framing(profile_or_name=None) -> Framing:
    """The framing of a profile (see `_profile` for what may be given)."""
    return frame(bending_range(_profile(profile_or_name)))


def _eye(f: Framing) -> rrb.EyeControls3D:
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=f.eye_mm, look_target=f.target_mm, eye_up=f.up)


def _twin_view(name: str, f: Framing, contents) -> rrb.Spatial3DView:
    # a dark solid background without a grid: the light mesh and the marker colours stand out on it
    return rrb.Spatial3DView(origin="/world", name=name, contents=contents, eye_controls=_eye(f),
                             background=rrb.Background(kind=rrb.BackgroundKind.SolidColor, color=VIEW_BACKGROUND),
                             line_grid=rrb.LineGrid3D(visible=False))


def build_blueprint(framing: Framing | None = None, robots: tuple[str, ...] | None = None) -> rrb.Blueprint:
    """The layout; `framing` of the 3D views (default: the default profile's), `robots` whose meshes the
    shape view leaves out (entity filters cannot match a name in the middle of a path)."""
    f = framing if framing is not None else profile_framing()
    robots = robots if robots is not None else (_profile(None).robot_id,)
    no_mesh = ["+ $origin/**"] + [f"- $origin/{r}/{infix}mesh" for r in robots for infix in ("", "reprocessed/")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                _twin_view("twin (3D)", f, ["+ $origin/**"]),
                _twin_view("shape in the bending plane (no mesh)", f, no_mesh),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/camera", name="camera"),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="/signals/sensors", name="sensors"),
                    rrb.TimeSeriesView(origin="/signals/error", name="marker error (mm)"),
                    rrb.TimeSeriesView(origin="/signals/diag", name="stage step time / latency (us)"),
                    rrb.TimeSeriesView(origin="/signals", name="all signals"),
                ),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="message_log_time"),
        collapse_panels=False,
    )


def blueprint_for(profile_or_name=None, robots: tuple[str, ...] = ()) -> rrb.Blueprint:
    """The blueprint framed on a profile (or a profile name or robot id, see `_profile`), its shape view
    leaving out the meshes of the profile's robot, of `robots` and of an unknown robot id given."""
    profile = _profile(profile_or_name)
    named = (profile_or_name,) if isinstance(profile_or_name, str) and profile_or_name != profile.name else ()
    return build_blueprint(frame(bending_range(profile)), tuple(dict.fromkeys((profile.robot_id, *robots, *named))))


def save_blueprint(path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    build_blueprint().save(APP_ID, str(path))
    return path


if __name__ == "__main__":  # pragma: no cover
    print(save_blueprint(sys.argv[1] if len(sys.argv) > 1 else "viewers/rerun/softtwin.rbl"))
