"""Class ids of the 3D boxes and channels of the semantic map: the one owner of both."""

from __future__ import annotations

VEHICLE = 0
HUMAN = 1

#: 3D class names, indexed by class id. Log files store these names.
CLASS_NAMES: tuple[str, ...] = ("vehicle", "human")
CLASS_IDS: dict[str, int] = {name: i for i, name in enumerate(CLASS_NAMES)}

#: Semantic-map channels: channel 0 is background, channel ``1 + class_id`` is that class.
SEMANTIC_CHANNELS: tuple[str, ...] = ("background", "vehicle", "human")

#: Fine-grained kinds a synthetic or imported object may carry, and the 3D class each maps to.
SUBTYPE_CLASS: dict[str, int] = {
    "car": VEHICLE,
    "van": VEHICLE,
    "truck": VEHICLE,
    "bus": VEHICLE,
    "pedestrian": HUMAN,
}


def semantic_channel(class_id: int) -> int:
    """Semantic-map channel of a 3D class id."""
    return 1 + class_id
