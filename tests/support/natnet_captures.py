"""Where the recorded NatNet captures live, and how to check decoded messages against their manifest.

The captures are not part of this repository (`../shared/natnet_captures/`
next to the main checkout; licences in that folder). `captures_dir()` finds
them: ``$NATNET_CAPTURES_DIR``, else ``<repo>/../shared/natnet_captures``, else
the same path next to the main checkout when the repository is a git worktree.
`as_manifest(msg)` turns a decoded message into the plain structure the
manifest's paths address (``a.b[0].c``, ``a[*].c``, ``a[3:7].c``, ``a#``), so a
manifest value is compared with what our decoder read, not with what our
encoder would write.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

from gcs.io import natnet as nn

REPO = Path(__file__).resolve().parents[2]
ENV_VAR = "NATNET_CAPTURES_DIR"


def _main_checkout(repo: Path) -> Path | None:
    """The main checkout of a git worktree (its `.git` is a file naming the worktree's git dir)."""
    dot_git = repo / ".git"
    if not dot_git.is_file():
        return None
    text = dot_git.read_text().strip()
    if not text.startswith("gitdir:"):
        return None
    gitdir = (repo / text.split(":", 1)[1].strip()).resolve()
    common = gitdir / "commondir"
    if not common.is_file():
        return None
    return (gitdir / common.read_text().strip()).resolve().parent


def candidate_dirs() -> list[Path]:
    out = []
    if os.environ.get(ENV_VAR):
        out.append(Path(os.environ[ENV_VAR]))
    out.append(REPO.parent / "shared" / "natnet_captures")
    main = _main_checkout(REPO)
    if main is not None:
        out.append(main.parent / "shared" / "natnet_captures")
    return out


def captures_dir() -> Path | None:
    """The capture folder (with its manifest.json), or None when it is absent."""
    for d in candidate_dirs():
        if (d / "manifest.json").is_file():
            return d
    return None


def skip_reason() -> str:
    return (
        "NatNet captures not found (looked in " + ", ".join(str(d) for d in candidate_dirs())
        + f"; set {ENV_VAR} to the folder holding manifest.json)"
    )


def load_manifest(d: Path) -> list[dict]:
    return json.loads((d / "manifest.json").read_text())["captures"]


# ------------------------------------------------------------ decoded message -> manifest vocabulary


def _rb_desc(d: nn.RigidBodyDescription) -> dict:
    return dict(kind="rigid_body", type_id=1, name=d.name, id=d.body_id, parent_id=d.parent_id,
                offset=list(d.offset_m),
                markers=[dict(offset=list(m.offset_m), active_label=m.active_label, name=m.name) for m in d.markers])


def _description(d: nn.Description) -> dict:
    if isinstance(d, nn.RigidBodyDescription):
        return _rb_desc(d)
    if isinstance(d, nn.MarkerSetDescription):
        return dict(kind="marker_set", type_id=0, name=d.name, marker_names=list(d.marker_names))
    if isinstance(d, nn.SkeletonDescription):
        return dict(kind="skeleton", type_id=2, name=d.name, id=d.skeleton_id, bones=[_rb_desc(b) for b in d.bones])
    if isinstance(d, nn.ForcePlateDescription):
        return dict(kind="force_plate", type_id=3, id=d.plate_id, serial=d.serial)
    if isinstance(d, nn.DeviceDescription):
        return dict(kind="device", type_id=4, id=d.device_id, name=d.name)
    if isinstance(d, nn.CameraDescription):
        return dict(kind="camera", type_id=5, name=d.name, position=list(d.position_m),
                    orientation_xyzw=list(d.orientation_xyzw))
    if isinstance(d, nn.AssetDescription):
        return dict(kind="asset", type_id=6, name=d.name, id=d.asset_id)
    assert isinstance(d, nn.OpaqueDescription)
    return dict(kind="opaque", type_id=d.type_id)


def _rigid_body(b: nn.RigidBody) -> dict:
    return dict(id=b.body_id, position=list(b.position_m), orientation_xyzw=list(b.orientation_xyzw),
                mean_error=b.mean_error_m, tracking_valid=b.tracking_valid)


def as_manifest(msg: nn.Message) -> dict:
    """The manifest's view of a decoded message."""
    if isinstance(msg, nn.ServerInfo):
        c = msg.connection
        out: dict[str, Any] = dict(type="server_info", app_name=msg.app_name, app_version=list(msg.app_version),
                                   natnet_version=list(msg.natnet_version), connection=None)
        if c is not None:
            out.update(connection=True, clock_hz=c.high_res_clock_frequency_hz, data_port=c.data_port,
                       multicast=c.is_multicast, multicast_group=list(c.multicast_group))
        return out
    if isinstance(msg, nn.ModelDef):
        return dict(type="modeldef", descriptions=[_description(d) for d in msg.descriptions],
                    rigid_body_ids={d.name: d.body_id for d in msg.rigid_bodies()})
    if isinstance(msg, nn.FrameOfData):
        return dict(
            type="frame", frame_number=msg.frame_number,
            marker_sets=[dict(name=m.name, markers=[list(p) for p in m.positions_m]) for m in msg.marker_sets],
            unlabeled_markers=[list(p) for p in msg.legacy_markers_m],
            rigid_bodies=[_rigid_body(b) for b in msg.rigid_bodies],
            skeletons=[dict(id=s.skeleton_id, rigid_bodies=[_rigid_body(b) for b in s.bodies]) for s in msg.skeletons],
            labeled_markers=[dict(model_marker=[m.model_id, m.member_id], position=list(m.position_m), size=m.size_m,
                                  params=m.params, residual=m.residual) for m in msg.labeled_markers],
            force_plates=[dict(id=d.device_id) for d in msg.force_plates],
            devices=[dict(id=d.device_id) for d in msg.devices],
            timecode=msg.timecode, timecode_subframe=msg.timecode_sub, timestamp=msg.timestamp_s,
            camera_mid_exposure=msg.camera_mid_exposure_ticks, camera_data_received=msg.camera_data_received_ticks,
            transmit=msg.transmit_ticks, params=msg.params,
        )
    if isinstance(msg, nn.Response):
        out = dict(type="response", length=len(msg.data))
        if len(msg.data) == 4:
            out.update(as_float32=nn.struct.unpack("<f", msg.data)[0], as_int32=nn.struct.unpack("<i", msg.data)[0])
        return out
    if isinstance(msg, nn.ConnectRequest):
        return dict(type="connect", name=msg.app_name, app_version=list(msg.app_version),
                    natnet_version=list(msg.natnet_version))
    if isinstance(msg, nn.Request):
        return dict(type="request", command=msg.command)
    if isinstance(msg, nn.RequestModelDef):
        return dict(type="request_modeldef")
    if isinstance(msg, nn.UnrecognizedRequest):
        return dict(type="unrecognized_request")
    return dict(type=type(msg).__name__)


# ------------------------------------------------------------ manifest paths

_TOKEN = re.compile(r"\.?([A-Za-z_][A-Za-z_0-9]*)|\[([^\]]*)\]")


def _tokens(path: str) -> list[tuple[str, object]]:
    out: list[tuple[str, object]] = []
    pos = 0
    while pos < len(path):
        m = _TOKEN.match(path, pos)
        if m is None:
            raise ValueError(f"bad manifest path {path!r} at {pos}")
        pos = m.end()
        if m.group(1) is not None:
            out.append(("key", m.group(1)))
        elif m.group(2) == "*" or ":" in m.group(2):
            bounds = [int(x) if x else None for x in m.group(2).split(":")] if m.group(2) != "*" else [None, None]
            out.append(("map", slice(*bounds)))
        else:
            out.append(("idx", int(m.group(2))))
    return out


def resolve(obj: Any, path: str) -> Any:
    """The value at a manifest path; `[*]` and `[a:b]` map the rest of the path over a list; `#` is a length."""
    length = path.endswith("#")
    tokens = _tokens(path[:-1] if length else path)

    def walk(value: Any, i: int) -> Any:
        for j in range(i, len(tokens)):
            kind, arg = tokens[j]
            if kind == "map":
                return [walk(v, j + 1) for v in value[arg]]
            value = value[arg]
        return len(value) if length else value

    return walk(obj, 0)


def mismatch(got: Any, want: Any, rel_tol: float | None, abs_tol: float | None, where: str = "") -> str | None:
    """None if `got` matches `want` (numbers within the tolerances), else a description."""
    if isinstance(want, bool) or want is None or isinstance(want, str):
        return None if got == want else f"{where}: got {got!r}, want {want!r}"
    if isinstance(want, (int, float)):
        if isinstance(got, bool) or not isinstance(got, (int, float)):
            return f"{where}: got {got!r}, want number {want!r}"
        if isinstance(want, int) and isinstance(got, int) and rel_tol is None and abs_tol is None:
            return None if got == want else f"{where}: got {got}, want {want}"
        ok = math.isclose(got, want, rel_tol=rel_tol or 1e-9, abs_tol=abs_tol or 0.0)
        return None if ok else f"{where}: got {got!r}, want {want!r} (rel {rel_tol}, abs {abs_tol})"
    if isinstance(want, dict):
        if not isinstance(got, dict) or set(got) != set(want):
            return f"{where}: got {got!r}, want {want!r}"
        for k in want:
            bad = mismatch(got[k], want[k], rel_tol, abs_tol, f"{where}.{k}")
            if bad:
                return bad
        return None
    if isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            return f"{where}: got {got!r}, want {want!r}"
        for i, (g, w) in enumerate(zip(got, want)):
            bad = mismatch(g, w, rel_tol, abs_tol, f"{where}[{i}]")
            if bad:
                return bad
        return None
    raise TypeError(f"unexpected manifest value {want!r}")


def check_expect(decoded: dict, expect: dict, rel_tol: float | None = None, abs_tol: float | None = None) -> list[str]:
    """Every manifest path whose value the decoded message does not have."""
    problems = []
    for path, want in expect.items():
        try:
            got = resolve(decoded, path)
        except (KeyError, IndexError, TypeError) as exc:
            problems.append(f"{path}: not in the decoded message ({exc!r})")
            continue
        bad = mismatch(got, want, rel_tol, abs_tol, path)
        if bad:
            problems.append(bad)
    return problems
