"""Grasp sampler on a known cup, the geometric judge's planted rejections, the VLM judge's
protocol against a fake OpenAI-compatible server on loopback."""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from fmb_tasks.assets.cups import CupParams
from fmb_tasks.datagen.grasps import (
    GraspCandidate,
    estimate_normals,
    sample_antipodal_grasps,
    select_diverse,
)
from fmb_tasks.datagen.judges import (
    GeometricJudge,
    JudgeError,
    OpenAIChatJudge,
    draw_grasp,
    make_judge,
    parse_verdict,
)
from fmb_tasks.datagen.scene import ObjectCloud, SceneGeometry

RADIUS, HEIGHT = 0.03, 0.10
CUP = CupParams(family="tumbler", height=HEIGHT, top_radius=RADIUS, bottom_radius=RADIUS,
                wall_thickness=0.004, base_thickness=0.006)


def _cylinder_cloud(centre: np.ndarray, n_theta: int = 72, n_z: int = 30) -> np.ndarray:
    theta, z = np.meshgrid(np.linspace(0, 2 * np.pi, n_theta, endpoint=False),
                           np.linspace(0.005, HEIGHT - 0.005, n_z), indexing="ij")
    return np.stack([RADIUS * np.cos(theta), RADIUS * np.sin(theta), z], -1).reshape(-1, 3) \
        + centre


def _geometry(centre: np.ndarray, com_height: float = 0.035) -> SceneGeometry:
    CUP.validate()
    return SceneGeometry(robot_base=np.array([-0.615, 0.0, 0.0]), table_z=0.0,
                         platform_center=np.array([0.0, 0.25]), platform_half_size=0.08,
                         platform_height=0.05, cup_position=centre, cup_rotation=np.eye(3),
                         cup=CUP, fill_height=0.05, com_height=com_height)


def _side_grasp(centre: np.ndarray, height: float, approach=(1.0, 0.0, 0.0)) -> GraspCandidate:
    a = np.asarray(approach, float)
    a /= np.linalg.norm(a)
    y = np.cross([0.0, 0.0, 1.0], a)
    y /= np.linalg.norm(y)
    rot = np.stack([np.cross(y, a), y, a], axis=1)
    mid = centre + [0, 0, height]
    contacts = np.stack([mid - RADIUS * y, mid + RADIUS * y])
    return GraspCandidate(position=mid + 0.005 * a, rotation=rot, width=2 * RADIUS,
                          contacts=contacts, contact_normals=np.stack([-y, y]), quality=1.0)


def test_normals_point_out_of_a_cylinder_seen_from_outside() -> None:
    centre = np.array([0.1, 0.0, 0.0])
    points = _cylinder_cloud(centre)
    radial = points - centre
    radial[:, 2] = 0
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    viewpoints = points + 0.5 * radial  # each point seen by a camera outside it
    normals = estimate_normals(points, viewpoints)
    assert np.einsum("ni,ni->n", normals, radial).min() > 0.95


def test_sampler_returns_antipodal_pairs_on_a_known_cylinder() -> None:
    centre = np.array([0.1, 0.0, 0.0])
    points = _cylinder_cloud(centre)
    radial = points - centre
    radial[:, 2] = 0
    normals = radial / np.linalg.norm(radial, axis=1, keepdims=True)
    rng = np.random.default_rng(0)
    grasps = sample_antipodal_grasps(points, normals, rng)
    assert len(grasps) > 50
    for g in grasps:
        # Contacts on opposite sides through the axis, normals anti-parallel along the jaw.
        assert g.width == pytest.approx(2 * RADIUS, abs=0.004)
        mid = g.contacts.mean(axis=0)
        assert np.linalg.norm(mid[:2] - centre[:2]) < 0.004
        assert g.contact_normals[0] @ g.contact_normals[1] < -0.9
        assert abs(g.closing_axis @ g.approach) < 1e-9
        np.testing.assert_allclose(g.rotation.T @ g.rotation, np.eye(3), atol=1e-9)
        assert np.linalg.det(g.rotation) == pytest.approx(1.0)
        assert g.quality > np.cos(np.deg2rad(25))
    # Many heights and approach directions, not one grasp repeated.
    kept = select_diverse(grasps, rng, max_count=40)
    heights = {round(float(g.contacts[:, 2].mean()), 2) for g in kept}
    assert len(kept) == 40 and len(heights) >= 4
    assert np.ptp([g.approach[2] for g in kept]) > 1.0


def test_sampler_proposes_on_the_widest_cup_the_gripper_can_open_around() -> None:
    # 7.6 cm across (the held-out split's widest cans) in the Panda's 8 cm opening.
    radius = 0.038
    theta, z = np.meshgrid(np.linspace(0, 2 * np.pi, 96, endpoint=False),
                           np.linspace(0.01, 0.09, 20), indexing="ij")
    radial = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], -1).reshape(-1, 3)
    points = radius * radial + np.stack([0 * theta, 0 * theta, z], -1).reshape(-1, 3)
    grasps = sample_antipodal_grasps(points, radial, np.random.default_rng(0))
    assert grasps and all(g.width == pytest.approx(2 * radius, abs=0.003) for g in grasps)


def test_sampler_finds_nothing_on_a_flat_wall() -> None:
    xs, zs = np.meshgrid(np.linspace(0, 0.2, 30), np.linspace(0, 0.2, 30))
    plane = np.stack([xs.ravel(), np.zeros(xs.size), zs.ravel()], -1)
    normals = np.tile([0.0, -1.0, 0.0], (len(plane), 1))
    assert sample_antipodal_grasps(plane, normals, np.random.default_rng(0)) == []


@pytest.mark.parametrize("case, reason", [
    ("good", "stable side grasp"),
    ("low", "table collision"),
    ("below", "from below"),
    ("far_side", "far side"),
    ("rim", "rim lip"),
    ("finger_inside", "finger inside the container"),
    ("below_com", "below the centre of mass"),
])
def test_geometric_judge_rejects_planted_bad_grasps_with_the_right_reason(case, reason) -> None:
    centre = np.array([0.0, 0.0, 0.0])
    # A heavy, full cup for the centre-of-mass case; the default elsewhere.
    geometry = _geometry(centre, com_height=0.055 if case == "below_com" else 0.035)
    grasps = {
        "good": _side_grasp(centre, 0.06),
        "low": _side_grasp(centre, 0.016),  # fingers 1.1 cm wide: within 0.8 cm of the table
        "below": _side_grasp(centre, 0.06, approach=(0.5, 0.0, 1.0)),
        "far_side": _side_grasp(centre, 0.06, approach=(-1.0, 0.0, 0.0)),
        "rim": _side_grasp(centre, HEIGHT - 0.004),
        "below_com": _side_grasp(centre, 0.045),
    }
    if case == "finger_inside":
        # Top-down pinch of the wall: one finger inside the opening, one outside.
        wall = np.array([0.0, RADIUS - 0.002, HEIGHT - 0.02])
        grasps[case] = GraspCandidate(
            position=wall + [0, 0, -0.005],
            rotation=np.stack([[-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]], axis=1),
            width=0.004, contacts=np.stack([wall - [0, 0.002, 0], wall + [0, 0.002, 0]]),
            contact_normals=np.array([[0, -1.0, 0], [0, 1.0, 0]]), quality=1.0)
    verdict = GeometricJudge().judge(grasps[case], geometry)
    assert verdict.accept == (case == "good")
    assert reason in verdict.reason
    assert 0.0 <= verdict.confidence <= 1.0


def _cloud() -> ObjectCloud:
    intrinsic = np.array([[100.0, 0, 64], [0, 100.0, 64], [0, 0, 1]])
    # Camera 0.5 m in front of the cup (+x), looking along -x (OpenCV axes: z forward).
    rot = np.array([[0, -1.0, 0], [0, 0, -1.0], [-1.0, 0, 0]])
    extrinsic = np.hstack([rot, -rot @ np.array([[0.5], [0.0], [0.06]])])
    return ObjectCloud(points=np.zeros((0, 3)), viewpoints=np.zeros((0, 3)),
                       image=np.full((128, 128, 3), 90, np.uint8), intrinsic=intrinsic,
                       extrinsic=extrinsic)


def test_grasp_drawing_marks_the_image() -> None:
    image = draw_grasp(_cloud(), _side_grasp(np.zeros(3), 0.06))
    assert image.shape == (512, 512, 3)
    assert (np.abs(image.astype(int) - 90).sum(axis=-1) > 60).sum() > 200


def test_parse_verdict_is_strict() -> None:
    ok = parse_verdict('Sure. {"accept": false, "confidence": 0.2, "reason": "hits  the table"}')
    assert ok.accept is False and ok.confidence == 0.2 and ok.reason == "hits the table"
    for bad in ["no json here", '{"accept": "yes", "confidence": 0.5, "reason": "x"}',
                '{"accept": true, "confidence": 1.5, "reason": "x"}',
                '{"accept": true, "confidence": 0.5}',
                '{"accept": true, "confidence": 0.5, "reason": "x", "extra": 1}']:
        with pytest.raises(ValueError):
            parse_verdict(bad)


class _FakeServer:
    """A tiny OpenAI-compatible chat-completions server on loopback with scripted replies."""

    def __init__(self, replies: list[tuple[int, str]]) -> None:
        self.replies = list(replies)
        self.requests: list[dict] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 - http.server's naming
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append(dict(path=self.path, body=body))
                status, content = outer.replies.pop(0) if outer.replies else (500, "")
                payload = json.dumps({"choices": [{"message": {"role": "assistant",
                                                               "content": content}}]})
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.end_headers()
                self.wfile.write(payload.encode())

            def log_message(self, *args) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> _FakeServer:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()


def test_vlm_judge_speaks_the_chat_completions_protocol_and_retries() -> None:
    good = '{"accept": true, "confidence": 0.8, "reason": "side grasp below the rim"}'
    with _FakeServer([(200, "I think it is fine"), (503, ""), (200, good)]) as server:
        judge = OpenAIChatJudge(base_url=server.url, model="qwen3-vl-test", timeout=5.0,
                                max_retries=3, retry_backoff=0.01)
        verdict = judge.judge(_side_grasp(np.zeros(3), 0.06), _geometry(np.zeros(3)), _cloud())
    assert verdict.accept and verdict.confidence == 0.8
    assert len(server.requests) == 3  # malformed answer and HTTP 503 were retried
    request = server.requests[-1]
    assert request["path"] == "/v1/chat/completions"
    assert request["body"]["model"] == "qwen3-vl-test"
    content = request["body"]["messages"][0]["content"]
    assert content[1]["image_url"]["url"].startswith("data:image/png;base64,")
    assert judge.name == f"vlm:qwen3-vl-test@{server.url}"


def test_vlm_judge_fails_loudly_after_its_retries() -> None:
    with _FakeServer([(500, "")] * 10) as server:
        judge = OpenAIChatJudge(base_url=server.url, model="m", timeout=5.0, max_retries=2,
                                retry_backoff=0.01)
        with pytest.raises(JudgeError, match="HTTP 500"):
            judge.judge(_side_grasp(np.zeros(3), 0.06), _geometry(np.zeros(3)), _cloud())
    assert len(server.requests) == 3


def test_make_judge_validates_its_arguments() -> None:
    assert make_judge("geometric").name == "geometric-v1"
    with pytest.raises(ValueError, match="valid judges: geometric, openai"):
        make_judge("qwen")
    with pytest.raises(ValueError, match="judge-url"):
        make_judge("openai")
