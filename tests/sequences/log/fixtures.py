"""Small, seeded sequences and the writers tests build logs with."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap_ros2.writer import Writer as Ros2Writer

from rho_track.geo import LocalFrame, yaw_to_enu_angle
from sequences import CameraInfo, Frame, GpsFix, SequenceMeta
from sequences.log.ros2 import MESSAGE_DEFINITIONS
from sequences.log.schema import METADATA_NAME, meta_to_record

T0 = 1_700_000_000_123_456_789  # ns; not a round number, so truncation would show
ORIGIN = (60.1699, 24.9384)  # Helsinki


def smooth_image(rng: np.random.Generator, h: int = 48, w: int = 64) -> np.ndarray:
    """An RGB image JPEG keeps well: low-frequency gradients with a random phase."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    ph = rng.uniform(0, 2 * np.pi, 3)
    chans = [127 + 100 * np.sin(xx / w * 2 * np.pi + ph[c] + c * yy / h) for c in range(3)]
    return np.clip(np.stack(chans, -1), 0, 255).astype(np.uint8)


def make_meta(model: str = "pinhole") -> SequenceMeta:
    return SequenceMeta(
        origin_lat=ORIGIN[0],
        origin_lon=ORIGIN[1],
        camera_model=model,  # type: ignore[arg-type]
        camera_height_m=1.55,
        source="synthetic",
        name="unit",
        extra={"note": "seeded test sequence"},
    )


def make_frames(
    n: int = 5, seed: int = 0, model: str = "pinhole", dt_ns: int = 100_000_000
) -> list[Frame]:
    """A walk eastwards with turning heading; GPS = GT + noise; odometry drifted."""
    rng = np.random.default_rng(seed)
    enu = LocalFrame(*ORIGIN)
    h, w = (32, 64) if model == "equirectangular" else (48, 64)
    K = np.array([[50.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]])
    frames = []
    for i in range(n):
        t = T0 + i * dt_ns
        gt = np.array([3.0 * i + 0.25, -1.5 * i + 0.125, (350.0 + 7.5 * i) % 360.0])
        gxy = gt[:2] + rng.normal(0, 2.0, 2)
        lat, lon, _ = enu.from_enu(gxy[0], gxy[1], 0.0)
        cov = np.diag([4.0, 4.0, 9.0])
        cov[0, 1] = cov[1, 0] = 0.5
        odom = np.array([0.9 * gt[0] + 1.0, 1.1 * gt[1] - 2.0, (gt[2] + 3.0 * i) % 360.0])
        camera = (
            CameraInfo("pinhole", w, h, K, (0.1, -0.02, 0.0, 0.0))
            if model == "pinhole"
            else CameraInfo("equirectangular", w, h)
        )
        gps = GpsFix(t, float(lat), float(lon), 12.5 + i, (float(gxy[0]), float(gxy[1])), cov)
        frames.append(Frame(i, t, smooth_image(rng, h, w), camera, gps, odom, gt))
    return frames


def _stamp(t: int) -> dict[str, int]:
    return {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}


def _odometry(t: int, frame_id: str, pose: np.ndarray) -> dict:
    th = float(yaw_to_enu_angle(pose[2]))
    return {
        "header": {"stamp": _stamp(t), "frame_id": frame_id},
        "child_frame_id": "base_link",
        "pose": {
            "pose": {
                "position": {"x": float(pose[0]), "y": float(pose[1]), "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": np.sin(th / 2), "w": np.cos(th / 2)},
            },
            "covariance": [0.0] * 36,
        },
        "twist": {
            "twist": {
                "linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                "angular": {"x": 0.0, "y": 0.0, "z": 0.0},
            },
            "covariance": [0.0] * 36,
        },
    }


def write_ros2_log(
    path: Path,
    frames: list[Frame],
    meta: SequenceMeta | None,
    image_bytes: list[bytes],
    no_fix_at: int | None = None,
) -> Path:
    """The same content as a Foxglove log, as a ROS 2 (cdr) MCAP written by
    mcap-ros2-support with the standard message definitions."""
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        s = {name: w.register_msgdef(name, text) for name, text in MESSAGE_DEFINITIONS.items()}
        if meta is not None:
            w.add_metadata(METADATA_NAME, meta_to_record(meta))
        for fr, data in zip(frames, image_bytes, strict=True):
            t = fr.timestamp_ns
            cam = fr.camera
            if cam.K is not None:
                p = np.zeros((3, 4))
                p[:, :3] = cam.K
                info = {
                    "header": {"stamp": _stamp(t), "frame_id": "camera"},
                    "height": cam.height,
                    "width": cam.width,
                    "distortion_model": "plumb_bob",
                    "d": list(cam.D),
                    "k": cam.K.reshape(9).tolist(),
                    "r": np.eye(3).reshape(9).tolist(),
                    "p": p.reshape(12).tolist(),
                    "binning_x": 0,
                    "binning_y": 0,
                    "roi": {
                        "x_offset": 0,
                        "y_offset": 0,
                        "height": 0,
                        "width": 0,
                        "do_rectify": False,
                    },
                }
                w.write_message("/camera/camera_info", s["sensor_msgs/msg/CameraInfo"], info, t, t)
            g = fr.gps
            assert g is not None
            status = -1 if fr.index == no_fix_at else 0
            fix = {
                "header": {"stamp": _stamp(g.timestamp_ns), "frame_id": "gps"},
                "status": {"status": status, "service": 1},
                "latitude": g.lat,
                "longitude": g.lon,
                "altitude": g.alt,
                "position_covariance": g.covariance_enu.reshape(9).tolist(),
                "position_covariance_type": 3,
            }
            w.write_message("/gps/fix", s["sensor_msgs/msg/NavSatFix"], fix, t, t)
            assert fr.odom is not None and fr.ground_truth is not None
            odom_t = s["nav_msgs/msg/Odometry"]
            w.write_message("/odom", odom_t, _odometry(t, "odom", fr.odom), t, t)
            w.write_message(
                "/ground_truth/odom", odom_t, _odometry(t, "map", fr.ground_truth), t, t
            )
            img = {
                "header": {"stamp": _stamp(t), "frame_id": "camera"},
                "format": "jpeg",
                "data": data,
            }
            w.write_message(
                "/camera/image/compressed", s["sensor_msgs/msg/CompressedImage"], img, t, t
            )
        w.finish()
    return path


def write_rosbag2(
    folder: Path,
    frames: list[Frame],
    *,
    topics: dict[str, str],
    encoding: str = "rgb8",
    gt_offset: tuple[float, float] = (0.0, 0.0),
    gt_frame: str = "map",
    covariance_type: int = 2,
    split_at: int | None = None,
) -> Path:
    """The frames as a rosbag2 folder written by ``rosbags`` (what ``ros2 bag record``
    writes, MCAP storage, no rho_track metadata): raw ``sensor_msgs/Image`` on
    ``topics["image"]``, CameraInfo, NavSatFix, odometry as ``/tf`` odom -> base_link, and
    ground truth as ``PoseStamped`` in ``gt_frame`` shifted by ``gt_offset`` metres.
    ``split_at``: frames from that index on go to a second file, listed in metadata.yaml
    (as a size-split recording)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(t: int, frame_id: str):
        return Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame_id)

    def quat(yaw: float):
        th = float(yaw_to_enu_angle(yaw))
        return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(th / 2), w=np.cos(th / 2))

    def image(t: int, rgb: np.ndarray):
        arr = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1], "mono8": rgb[:, :, 1]}[encoding]
        arr = np.ascontiguousarray(arr)
        h, w = arr.shape[:2]
        return T["sensor_msgs/msg/Image"](
            header=header(t, "camera"), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=arr.strides[0], data=arr.reshape(-1).view(np.uint8),
        )  # fmt: skip

    chunks = [frames] if split_at is None else [frames[:split_at], frames[split_at:]]
    folder.mkdir(parents=True)
    names = []
    for k, part in enumerate(chunks):
        sub = folder / f"part{k}"
        with Writer(sub, version=8, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {
                "image": (topics["image"], "sensor_msgs/msg/Image"),
                "calibration": (topics["calibration"], "sensor_msgs/msg/CameraInfo"),
                "gps": (topics["gps"], "sensor_msgs/msg/NavSatFix"),
                "odom": ("/tf", "tf2_msgs/msg/TFMessage"),
                "ground_truth": (topics["ground_truth"], "geometry_msgs/msg/PoseStamped"),
            }
            if frames[0].camera.K is None:  # a panorama: no camera info
                del conns["calibration"]
            c = {r: w.add_connection(tp, mt, typestore=ts) for r, (tp, mt) in conns.items()}
            for fr in part:
                t = fr.timestamp_ns
                cam, g = fr.camera, fr.gps
                assert g is not None and fr.odom is not None and fr.ground_truth is not None
                p = np.zeros((3, 4))
                p[:, :3] = cam.K if cam.K is not None else 0.0
                info = T["sensor_msgs/msg/CameraInfo"](
                    header=header(t, "camera"), height=cam.height, width=cam.width,
                    distortion_model="plumb_bob", d=np.array(cam.D, np.float64),
                    k=p[:, :3].reshape(9).copy(), r=np.eye(3).reshape(9),
                    p=p.reshape(12), binning_x=0, binning_y=0,
                    roi=T["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    ),
                )  # fmt: skip
                fix = T["sensor_msgs/msg/NavSatFix"](
                    header=header(g.timestamp_ns, "gps"),
                    status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                    latitude=g.lat, longitude=g.lon, altitude=g.alt,
                    position_covariance=g.covariance_enu.reshape(9).astype(np.float64),
                    position_covariance_type=covariance_type,
                )  # fmt: skip
                o = fr.odom
                tf = T["tf2_msgs/msg/TFMessage"](transforms=[
                    T["geometry_msgs/msg/TransformStamped"](
                        header=header(t, "map"), child_frame_id="odom",
                        transform=T["geometry_msgs/msg/Transform"](
                            translation=T["geometry_msgs/msg/Vector3"](x=5.0, y=0.0, z=0.0),
                            rotation=quat(90.0),
                        ),
                    ),
                    T["geometry_msgs/msg/TransformStamped"](
                        header=header(t, "odom"), child_frame_id="base_link",
                        transform=T["geometry_msgs/msg/Transform"](
                            translation=T["geometry_msgs/msg/Vector3"](x=o[0], y=o[1], z=0.0),
                            rotation=quat(o[2]),
                        ),
                    ),
                ])  # fmt: skip
                gt = fr.ground_truth
                pose = T["geometry_msgs/msg/PoseStamped"](
                    header=header(t, gt_frame),
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](
                            x=gt[0] + gt_offset[0], y=gt[1] + gt_offset[1], z=0.0
                        ),
                        orientation=quat(gt[2]),
                    ),
                )  # fmt: skip
                msgs = {"calibration": info, "gps": fix, "odom": tf, "ground_truth": pose}
                for role, m in msgs.items():
                    if role not in c:
                        continue
                    w.write(c[role], t, ts.serialize_cdr(m, conns[role][1]))
                w.write(c["image"], t, ts.serialize_cdr(image(t, fr.image), conns["image"][1]))
        (mcap,) = sub.glob("*.mcap")
        name = f"{folder.name}_{k}.mcap"
        mcap.rename(folder / name)
        names.append(name)
        meta_k = (sub / "metadata.yaml").read_text()
        (sub / "metadata.yaml").unlink()
        sub.rmdir()
    # one metadata.yaml listing every file, as rosbag2 writes for a split recording
    text = meta_k.replace(f"- {mcap.name}", "\n".join(f"  - {n}" for n in names).lstrip())
    (folder / "metadata.yaml").write_text(text)
    return folder
