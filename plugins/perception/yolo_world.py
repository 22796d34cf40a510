"""YOLO-World + SAM + CLIP perception, the detectors of the paper's supplementary (paper 3.2, Object Update).

YOLO-World finds boxes of the current vocabulary, Segment Anything turns each
box into a mask and open_clip embeds the box's crop as the visual feature.
The models are an optional extra (``pip install .[vfm]``) and load from local
files in ``perception.weights_dir`` (:class:`YoloWorldConfig`); nothing is downloaded. The model
calls sit behind three small callables so the adapter (model outputs ->
detections) is testable with fake models.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from msgnav_replay.config import Fraction, Name, PerceptionConfig, config_section
from msgnav_replay.dataset import Frame, Scene
from msgnav_replay.perception import Detection, PerceptionError

CROP_PADDING_PX = 20
"""Pixels added around a box before it is embedded (as ConceptGraphs does)."""


@config_section
class YoloWorldConfig(PerceptionConfig):
    """The perception section of the yolo-world plugin: the core keys, the weight files and the device."""

    weights_dir: Name | None = None
    """Folder holding the YOLO-World, SAM and CLIP weights."""
    yolo_world_weights: Name = "yolov8l-worldv2.pt"
    """YOLO-World checkpoint file name inside ``weights_dir``."""
    sam_weights: Name = "sam_vit_h_4b8939.pth"
    """Segment Anything checkpoint file name inside ``weights_dir``."""
    sam_model_type: Name = "vit_h"
    """SAM architecture of ``sam_weights`` (vit_h, vit_l, vit_b)."""
    clip_model: Name = "ViT-H-14"
    """open_clip architecture of ``clip_weights``."""
    clip_weights: Name = "open_clip_vit_h_14_laion2b.bin"
    """open_clip checkpoint file name inside ``weights_dir``."""
    detection_confidence: Fraction = 0.1
    """Boxes scoring below this are dropped."""
    device: Name = "cpu"
    """Torch device of the models."""


@dataclass(frozen=True)
class BoxPredictions:
    """Detector output for one image."""

    boxes: np.ndarray
    """float [N, 4] pixel boxes (x0, y0, x1, y1)."""
    scores: np.ndarray
    """float [N] confidences."""
    class_ids: np.ndarray
    """int [N] indices into the vocabulary the detector was given."""


Detector = Callable[[np.ndarray, Sequence[str]], BoxPredictions]
"""(rgb uint8 [H, W, 3], vocabulary) -> boxes."""
Segmenter = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(rgb, boxes [N, 4]) -> bool masks [N, H, W]."""
Embedder = Callable[[list[np.ndarray]], np.ndarray]
"""(list of rgb crops) -> float [N, D] features."""


def _to_numpy(values: object) -> np.ndarray:
    """A torch tensor or array-like as a numpy array."""
    if hasattr(values, "detach"):
        values = values.detach().cpu().numpy()
    return np.asarray(values)


def boxes_from_ultralytics(result: object) -> BoxPredictions:
    """An ultralytics ``Results`` (``.boxes.xyxy``, ``.boxes.conf``, ``.boxes.cls``) as
    :class:`BoxPredictions`."""
    boxes = result.boxes
    return BoxPredictions(
        boxes=_to_numpy(boxes.xyxy).astype(np.float64).reshape(-1, 4),
        scores=_to_numpy(boxes.conf).astype(np.float64).ravel(),
        class_ids=_to_numpy(boxes.cls).astype(np.int64).ravel(),
    )


def best_mask(masks: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """SAM's multi-mask output for one box -> the mask with the highest predicted IoU score."""
    return np.asarray(masks)[int(np.argmax(scores))].astype(bool)


def padded_crop(rgb: np.ndarray, box: np.ndarray, padding: int = CROP_PADDING_PX) -> np.ndarray:
    """rgb[y0 - p : y1 + p, x0 - p : x1 + p], clipped to the image, at least 1x1."""
    height, width = rgb.shape[:2]
    x0, y0 = max(0, int(np.floor(box[0])) - padding), max(0, int(np.floor(box[1])) - padding)
    x1, y1 = min(width, int(np.ceil(box[2])) + padding), min(height, int(np.ceil(box[3])) + padding)
    return rgb[y0 : max(y1, y0 + 1), x0 : max(x1, x0 + 1)]


def detections_from_outputs(
    predictions: BoxPredictions,
    masks: np.ndarray,
    features: np.ndarray | None,
    vocabulary: Sequence[str],
    *,
    min_confidence: float,
    min_mask_pixels: int,
) -> list[Detection]:
    """Model outputs -> detections: drop low scores, class ids outside the vocabulary and tiny masks; features
    are L2-normalised (a zero feature becomes None)."""
    detections = []
    for index in range(len(predictions.scores)):
        score, class_id = float(predictions.scores[index]), int(predictions.class_ids[index])
        if score < min_confidence or not 0 <= class_id < len(vocabulary):
            continue
        mask = np.asarray(masks[index]).astype(bool)
        if mask.sum() < min_mask_pixels:
            continue
        feature = None
        if features is not None:
            vector = np.asarray(features[index], dtype=np.float32)
            norm = float(np.linalg.norm(vector))
            feature = vector / norm if norm > 0 and np.isfinite(norm) else None
        detections.append(
            Detection(mask=mask, category=vocabulary[class_id], confidence=score, feature=feature)
        )
    return detections


@dataclass
class VfmModels:
    detector: Detector
    segmenter: Segmenter
    embedder: Embedder | None


def weight_paths(config: YoloWorldConfig) -> dict[str, Path]:
    """The three checkpoint files in ``weights_dir``; a :class:`PerceptionError` names the first one
    missing."""
    if not config.weights_dir:
        raise PerceptionError(
            "yolo-world plugin: set perception.weights_dir to the folder holding the weights"
        )
    folder = Path(config.weights_dir)
    paths = {
        "perception.yolo_world_weights": folder / config.yolo_world_weights,
        "perception.sam_weights": folder / config.sam_weights,
        "perception.clip_weights": folder / config.clip_weights,
    }
    for field_name, path in paths.items():
        if not path.is_file():
            raise PerceptionError(f"yolo-world plugin: missing weights file {path} ({field_name})")
    return paths


def load_vfm_models(config: YoloWorldConfig) -> VfmModels:
    """YOLO-World, SAM and open_clip from local files (needs the ``vfm`` extra)."""
    paths = weight_paths(config)
    try:
        import open_clip
        import torch
        from PIL import Image
        from segment_anything import SamPredictor, sam_model_registry
        from ultralytics import YOLOWorld
    except ImportError as error:
        raise PerceptionError(
            f"yolo-world plugin needs the vfm extra: pip install '.[vfm]' ({error})"
        ) from None

    yolo = YOLOWorld(str(paths["perception.yolo_world_weights"]))
    classes: list[list[str]] = [[]]

    def detect(rgb: np.ndarray, vocabulary: Sequence[str]) -> BoxPredictions:
        if classes[0] != list(vocabulary):
            yolo.set_classes(list(vocabulary))
            classes[0] = list(vocabulary)
        result = yolo.predict(
            np.ascontiguousarray(rgb[..., ::-1]),
            conf=config.detection_confidence,
            device=config.device,
            verbose=False,
        )[0]  # ultralytics expects BGR arrays
        return boxes_from_ultralytics(result)

    sam = sam_model_registry[config.sam_model_type](checkpoint=str(paths["perception.sam_weights"]))
    predictor = SamPredictor(sam.to(config.device))

    def segment(rgb: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        if len(boxes) == 0:
            return np.zeros((0, *rgb.shape[:2]), dtype=bool)
        predictor.set_image(rgb)
        return np.stack([best_mask(*predictor.predict(box=box, multimask_output=True)[:2]) for box in boxes])

    clip, _, preprocess = open_clip.create_model_and_transforms(
        config.clip_model, pretrained=str(paths["perception.clip_weights"]), device=config.device
    )
    clip.eval()

    def embed(crops: list[np.ndarray]) -> np.ndarray:
        batch = torch.stack([preprocess(Image.fromarray(crop)) for crop in crops]).to(config.device)
        with torch.no_grad():
            return clip.encode_image(batch).float().cpu().numpy()

    return VfmModels(detector=detect, segmenter=segment, embedder=embed)


class YoloWorldPerception:
    """Open-vocabulary detection with YOLO-World boxes, SAM masks and CLIP features."""

    name = "yolo-world"
    config_class = YoloWorldConfig

    def __init__(self, config: YoloWorldConfig, scene: Scene, *, models: VfmModels | None = None):
        """``models`` replaces the real models (tests); by default they load from ``config.weights_dir``."""
        self.config = config
        self.models = models if models is not None else load_vfm_models(config)

    def detect(self, frame: Frame, vocabulary: Sequence[str]) -> list[Detection]:
        vocabulary = list(vocabulary)
        predictions = self.models.detector(frame.rgb, vocabulary)
        keep = predictions.scores >= self.config.detection_confidence
        predictions = BoxPredictions(
            predictions.boxes[keep], predictions.scores[keep], predictions.class_ids[keep]
        )
        if len(predictions.scores) == 0:
            return []
        masks = self.models.segmenter(frame.rgb, predictions.boxes)
        features = None
        if self.models.embedder is not None:
            features = self.models.embedder([padded_crop(frame.rgb, box) for box in predictions.boxes])
        return detections_from_outputs(
            predictions,
            masks,
            features,
            vocabulary,
            min_confidence=self.config.detection_confidence,
            min_mask_pixels=self.config.min_mask_pixels,
        )
