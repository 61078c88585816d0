"""Grasp judges: score each proposal with a confidence and a one-line reason before planning.

The paper asks Qwen3-VL to judge grasps drawn onto the scene image. Two judges share one
interface here:

- ``GeometricJudge`` (default) works offline and deterministically from the scene geometry. It
  rejects the failure classes the paper's prompt names: table collision, a finger inside the
  container, an infeasible approach, an unstable contact region, and a grasp that would leave
  the cup badly oriented for transport.
- ``OpenAIChatJudge`` sends the drawn grasp image to any OpenAI-compatible chat-completions
  server (e.g. a local vLLM or llama.cpp server running Qwen3-VL) and parses a strict JSON
  verdict, with timeouts and retries.

Datasets record ``judge.name``; a dataset filtered by the geometric judge must never be
described as VLM-filtered.
"""

from __future__ import annotations

import base64
import json
import re
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from fmb_tasks.datagen.grasps import MAX_OPENING, GraspCandidate, gripper_points
from fmb_tasks.datagen.scene import ObjectCloud, SceneGeometry

JUDGES = ("geometric", "openai")


@dataclass(frozen=True)
class Verdict:
    accept: bool
    confidence: float  # in [0, 1]; the ranking key among accepted grasps
    reason: str  # one line


class GraspJudge(Protocol):
    name: str

    def judge(self, candidate: GraspCandidate, geometry: SceneGeometry,
              cloud: ObjectCloud) -> Verdict: ...


@dataclass(frozen=True)
class GeometricJudgeSettings:
    table_clearance: float = 0.008  # m between the lowest gripper point and the table
    max_upward_approach: float = 0.25  # approach z component above which it comes from below
    max_backward_approach: float = -0.3  # cos of approach vs base->cup below which: far side
    min_contact_height: float = 0.015  # m above the cup's bottom: the base edge
    rim_margin: float = 0.012  # m below the rim: the thin lip
    max_axis_offset: float = 0.3  # closing line offset from the cup axis, x outer radius
    max_closing_tilt_deg: float = 20.0  # closing axis vs horizontal
    open_margin: float = 0.006  # m the open fingers keep around the cup, where they can
    min_open_margin: float = 0.002  # m per side at least: a wide cup may leave less than above
    approach_distance: float = 0.08  # m of straight approach swept for collisions


class GeometricJudge:
    """Rule-based grasp feasibility from the scene geometry, in the paper's failure classes."""

    name = "geometric-v1"

    def __init__(self, settings: GeometricJudgeSettings = GeometricJudgeSettings()) -> None:
        self.settings = settings

    def judge(self, candidate: GraspCandidate, geometry: SceneGeometry,
              cloud: ObjectCloud | None = None) -> Verdict:
        s = self.settings
        approach, closing = candidate.approach, candidate.closing_axis
        to_cup = geometry.cup_position[:2] - geometry.robot_base[:2]
        to_cup /= max(np.linalg.norm(to_cup), 1e-9)
        horizontal = np.linalg.norm(approach[:2])
        if approach[2] > s.max_upward_approach:
            return Verdict(False, 0.0, "infeasible approach: the hand would come from below "
                                       "the cup, through the table")
        if horizontal > 0.3 and approach[:2] @ to_cup / horizontal < s.max_backward_approach:
            return Verdict(False, 0.0, "infeasible approach: from the far side of the cup, the "
                                       "arm would have to reach around it")
        # Collision and cavity checks on the gripper opened for the approach.
        opening = min(MAX_OPENING, candidate.width + 2 * s.open_margin)
        parts = gripper_points(candidate, opening=opening)
        lowest = min(p[:, 2].min() for p in parts.values())
        if lowest < geometry.table_z + s.table_clearance:
            return Verdict(False, 0.0, f"table collision: the open gripper's lowest point is "
                                       f"{100 * (lowest - geometry.table_z):.1f} cm from the "
                                       f"table top (needs {100 * s.table_clearance:.1f})")
        for fraction in np.linspace(0.0, 1.0, 6):
            back = fraction * s.approach_distance * approach
            if any(geometry.inside_cup_solid(p - back).any() for p in parts.values()):
                return Verdict(False, 0.0, "infeasible approach: the open gripper would hit the "
                                           "cup on its way in")
        for finger in ("finger_left", "finger_right"):
            local = geometry.to_cup_frame(parts[finger])
            radial = np.linalg.norm(local[:, :2], axis=1)
            floor = geometry.cup.base_thickness
            inside = ((local[:, 2] > floor) & (local[:, 2] < geometry.rim_height)
                      & (radial < geometry.inner_radius(local[:, 2])))
            if inside.any():
                return Verdict(False, 0.0, "finger inside the container: one finger would "
                                           "enter the cup's opening")
        contacts = geometry.to_cup_frame(candidate.contacts)
        heights = contacts[:, 2]
        if heights.min() < s.min_contact_height:
            return Verdict(False, 0.0, "unstable contact region: at the base edge of the cup")
        if heights.max() > geometry.rim_height - s.rim_margin:
            return Verdict(False, 0.0, "unstable contact region: on the thin rim lip")
        radial = np.linalg.norm(contacts[:, :2], axis=1)
        if np.any(radial > geometry.outer_radius(heights) + 0.004):
            return Verdict(False, 0.0, "unstable contact region: on the handle, not the body")
        if candidate.width + 2 * s.min_open_margin > MAX_OPENING:
            return Verdict(False, 0.0, "infeasible approach: the cup is too wide here for the "
                                       "open gripper")
        # Transport: the closing line should pass near the axis, level, at or above the COM.
        mid = contacts.mean(axis=0)
        offset = np.linalg.norm(mid[:2]) / geometry.max_radius
        if offset > s.max_axis_offset:
            return Verdict(False, 0.0, "unfavourable transport pose: the grasp is off the cup "
                                       "axis, so the cup would swing and tilt when lifted")
        closing_tilt = np.rad2deg(np.arcsin(min(1.0, abs(closing[2]))))
        if closing_tilt > s.max_closing_tilt_deg:
            return Verdict(False, 0.0, "unfavourable transport pose: the closing axis is not "
                                       "level, so the cup would pivot in the fingers")
        if mid[2] < geometry.com_height:
            return Verdict(False, 0.0, "unfavourable transport pose: grasped below the centre "
                                       "of mass, the filled cup would topple in the fingers")
        # Accepted: confidence from antipodal quality, a level approach towards the robot's
        # reach, and a contact height in the upper-middle of the body.
        ideal = 0.5 * (geometry.com_height + geometry.rim_height - s.rim_margin)
        span = max(geometry.rim_height - s.rim_margin - geometry.com_height, 1e-3)
        height_score = max(0.0, 1.0 - abs(mid[2] - ideal) / span)
        level_score = max(0.0, 1.0 - abs(approach[2]))
        toward_score = 0.5 * (1.0 + (approach[:2] @ to_cup) / max(horizontal, 1e-9))
        confidence = (0.4 * candidate.quality + 0.25 * height_score + 0.2 * level_score
                      + 0.15 * toward_score)
        return Verdict(True, float(np.clip(confidence, 0.0, 1.0)),
                       f"stable side grasp at {100 * mid[2]:.1f} cm, "
                       f"{closing_tilt:.0f} deg closing tilt, approach "
                       f"{np.rad2deg(np.arcsin(np.clip(-approach[2], -1, 1))):.0f} deg down")


# ------------------------------------------------------------------------ drawing --
def project(points: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """World points (N, 3) to pixel coordinates (N, 2) with OpenCV camera matrices."""
    cam = points @ extrinsic[:, :3].T + extrinsic[:, 3]
    uv = cam @ intrinsic.T
    return uv[:, :2] / np.maximum(uv[:, 2:3], 1e-6)


def draw_grasp(cloud: ObjectCloud, candidate: GraspCandidate, scale: int = 4) -> np.ndarray:
    """The scene image with the gripper's outline projected onto it (RGB uint8, upscaled)."""
    image = cv2.resize(cloud.image, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
    colours = {"finger_left": (255, 40, 40), "finger_right": (40, 120, 255),
               "palm": (40, 220, 40)}
    for name, pts in gripper_points(candidate, spacing=0.006).items():
        uv = project(pts, cloud.intrinsic, cloud.extrinsic) * scale
        hull = cv2.convexHull(uv.astype(np.float32)).astype(np.int32)
        cv2.polylines(image, [hull], isClosed=True, color=colours[name], thickness=2)
    for contact in project(candidate.contacts, cloud.intrinsic, cloud.extrinsic) * scale:
        cv2.circle(image, (int(contact[0]), int(contact[1])), 4, (255, 255, 0), -1)
    return image


# ------------------------------------------------------------- VLM (OpenAI protocol) --
JUDGE_PROMPT = (
    "You are checking a robot grasp before a liquid-filled cup is carried to a platform. "
    "The image shows the scene with a parallel-jaw gripper drawn on it: red and blue outlines "
    "are the two fingers, green is the palm, yellow dots are the finger contacts. Reject the "
    "grasp if the gripper would hit the table, if a finger would go inside the cup, if the "
    "approach direction is infeasible for a robot arm standing behind the table, if the "
    "contacts are on an unstable region (rim lip, base edge, handle), or if the cup would "
    "tilt or swing during transport. Answer with one JSON object only: "
    '{"accept": true or false, "confidence": number between 0 and 1, '
    '"reason": "one short sentence"}.'
)


class JudgeError(RuntimeError):
    """The judge server gave no valid verdict within the retries."""


def parse_verdict(text: str) -> Verdict:
    """Strictly parse the model's answer: exactly one JSON object with the three fields."""
    match = re.search(r"\{.*\}", text, flags=re.DOTALL)
    if match is None:
        raise ValueError(f"no JSON object in the answer: {text[:120]!r}")
    data = json.loads(match.group(0))
    if set(data) != {"accept", "confidence", "reason"}:
        raise ValueError(f"answer must have exactly accept, confidence, reason; got "
                         f"{sorted(data)}")
    if not isinstance(data["accept"], bool):
        raise ValueError("accept must be a boolean")
    confidence = data["confidence"]
    if isinstance(confidence, bool) or not isinstance(confidence, int | float) or not (
            0.0 <= confidence <= 1.0):
        raise ValueError(f"confidence must be a number in [0, 1], got {confidence!r}")
    reason = data["reason"]
    if not isinstance(reason, str) or not reason.strip():
        raise ValueError("reason must be a non-empty string")
    return Verdict(data["accept"], float(confidence), " ".join(reason.split()))


@dataclass
class OpenAIChatJudge:
    """Judges the drawn grasp image with a vision-language model behind an OpenAI-compatible
    ``/chat/completions`` endpoint. Network errors, HTTP 5xx/429 and unparsable answers are
    retried; after ``max_retries`` a ``JudgeError`` is raised (never a silent accept)."""

    base_url: str
    model: str
    api_key: str | None = None
    timeout: float = 30.0
    max_retries: int = 3
    retry_backoff: float = 0.5  # s, doubled after each failed try

    @property
    def name(self) -> str:
        return f"vlm:{self.model}@{self.base_url}"

    def _request(self, image_png: bytes) -> str:
        body = {
            "model": self.model,
            "temperature": 0.0,
            "max_tokens": 120,
            "messages": [{"role": "user", "content": [
                {"type": "text", "text": JUDGE_PROMPT},
                {"type": "image_url", "image_url": {
                    "url": "data:image/png;base64," + base64.b64encode(image_png).decode()}},
            ]}],
        }
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        request = urllib.request.Request(self.base_url.rstrip("/") + "/chat/completions",
                                         data=json.dumps(body).encode(), headers=headers)
        with urllib.request.urlopen(request, timeout=self.timeout) as response:
            payload = json.loads(response.read())
        return payload["choices"][0]["message"]["content"]

    def judge(self, candidate: GraspCandidate, geometry: SceneGeometry,
              cloud: ObjectCloud) -> Verdict:
        ok, png = cv2.imencode(".png", cv2.cvtColor(draw_grasp(cloud, candidate),
                                                    cv2.COLOR_RGB2BGR))
        if not ok:
            raise JudgeError("could not encode the grasp image")
        errors: list[str] = []
        delay = self.retry_backoff
        for attempt in range(self.max_retries + 1):
            try:
                return parse_verdict(self._request(png.tobytes()))
            except urllib.error.HTTPError as error:
                errors.append(f"HTTP {error.code}")
                if error.code < 500 and error.code != 429:
                    break  # a client error will not fix itself
            except (urllib.error.URLError, TimeoutError, OSError) as error:
                errors.append(f"connection: {error}")
            except (ValueError, KeyError, IndexError, TypeError) as error:
                errors.append(f"bad answer: {error}")
            if attempt < self.max_retries:
                time.sleep(delay)
                delay *= 2
        raise JudgeError(f"{self.name} gave no valid verdict: {'; '.join(errors)}")


def make_judge(name: str, base_url: str | None = None, model: str | None = None,
               api_key: str | None = None, timeout: float = 30.0) -> GraspJudge:
    if name == "geometric":
        return GeometricJudge()
    if name == "openai":
        if not base_url or not model:
            raise ValueError("the openai judge needs --judge-url and --judge-model")
        return OpenAIChatJudge(base_url=base_url, model=model, api_key=api_key, timeout=timeout)
    raise ValueError(f"unknown judge {name!r}; valid judges: {', '.join(JUDGES)}")
