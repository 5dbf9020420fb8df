"""How well a viseme track matches known phone timing (pure numpy; training and bench use it).

- Frame accuracy in the seven mouth classes of :data:`predictor.visemes.MOUTH_CLASSES`, frames
  within :data:`BOUNDARY_S` of a phone boundary not scored (the label there is a matter of
  convention, not of hearing).
- Balanced accuracy: the mean of the per-class recalls over the classes present.
- Bilabial closures caught: a /p b m/ stretch counts when some frame from 20 ms before it to
  20 ms after it has PP on top or a PP weight of at least 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from predictor.visemes import FRAME_RATE_HZ, MOUTH_CLASS_OF, MOUTH_CLASSES, VISEMES

BOUNDARY_S = 0.02
CLOSURE_MARGIN_S = 0.02
_PP = VISEMES.index("PP")


@dataclass
class Score:
    """Counts that add up over files; :meth:`summary` turns them into figures."""

    confusion: npt.NDArray[np.int64]  # (7, 7): true class x predicted class, scored frames
    closures: int = 0
    closures_caught: int = 0

    @classmethod
    def empty(cls) -> Score:
        """No frames yet."""
        n = len(MOUTH_CLASSES)
        return cls(np.zeros((n, n), np.int64))

    def add(self, other: Score) -> None:
        """Add another file's counts."""
        self.confusion += other.confusion
        self.closures += other.closures
        self.closures_caught += other.closures_caught

    @property
    def accuracy(self) -> float:
        """Share of scored frames in the right mouth class."""
        total = self.confusion.sum()
        return float(np.trace(self.confusion) / total) if total else 0.0

    @property
    def balanced_accuracy(self) -> float:
        """Mean recall over the classes with scored frames."""
        rows = self.confusion.sum(axis=1)
        present = rows > 0
        if not present.any():
            return 0.0
        return float(np.mean(np.diag(self.confusion)[present] / rows[present]))

    @property
    def closure_rate(self) -> float:
        """Share of /p b m/ stretches with the lips shown closed."""
        return self.closures_caught / self.closures if self.closures else 0.0

    def recalls(self) -> dict[str, float]:
        """Recall of each mouth class (NaN where no frame has it)."""
        rows = self.confusion.sum(axis=1)
        return {
            name: float(self.confusion[k, k] / rows[k]) if rows[k] else float("nan")
            for k, name in enumerate(MOUTH_CLASSES)
        }


def score_classes(
    predicted: npt.NDArray[np.int64],
    labels: npt.NDArray[np.int64],
    boundary_distance: npt.NDArray[np.float64],
    closed: npt.NDArray[np.bool_] | None = None,
) -> Score:
    """Score predicted mouth classes (one per frame) against viseme ``labels``.

    ``closed`` (per frame: the lips are shown closed) is what the closure count reads; without it,
    frames predicted as the closed class.
    """
    n = min(len(predicted), len(labels))
    pred, lab, dist = predicted[:n], labels[:n], boundary_distance[:n]
    true_class = np.asarray(MOUTH_CLASS_OF)[lab]
    keep = dist >= BOUNDARY_S
    k = len(MOUTH_CLASSES)
    conf = np.zeros((k, k), np.int64)
    np.add.at(conf, (true_class[keep], pred[keep]), 1)
    shut = (pred == MOUTH_CLASS_OF[_PP]) if closed is None else closed[:n]
    score = Score(conf)
    bilabial = lab == _PP
    margin = round(CLOSURE_MARGIN_S * FRAME_RATE_HZ)
    i = 0
    while i < n:
        if not bilabial[i]:
            i += 1
            continue
        j = i
        while j < n and bilabial[j]:
            j += 1
        score.closures += 1
        if shut[max(0, i - margin) : min(n, j + margin)].any():
            score.closures_caught += 1
        i = j
    return score


def score_track(
    weights: npt.NDArray[np.float64],
    labels: npt.NDArray[np.int64],
    boundary_distance: npt.NDArray[np.float64],
) -> Score:
    """Score a viseme weight track ``(n, 15)``."""
    top = np.argmax(weights, axis=1)
    pred = np.asarray(MOUTH_CLASS_OF, np.int64)[top]
    closed = (top == _PP) | (weights[:, _PP] >= 0.5)
    return score_classes(pred, labels, boundary_distance, closed)


# ---------------------------------------------------------------- known sentences (RAVDESS)
#: Mouth-class anchors each RAVDESS sentence must show in this order (vowels whose North
#: American pronunciation varies between open and rounded, "talking" and "dogs", are left out).
SENTENCE_ANCHORS: dict[str, tuple[str, ...]] = {
    # kids (spread) are (open) talking-ing (spread) by (closed, open) the door (rounded)
    "Kids are talking by the door": ("spread", "open", "spread", "closed", "open", "rounded"),
    # are (open) sitting (spread) by (closed, open) the door (rounded)
    "Dogs are sitting by the door": ("open", "spread", "closed", "open", "rounded"),
}
#: Where "by" lies in both RAVDESS sentences, as shares of the sounding span (after "Kids are
#: talking" / "Dogs are sitting", before "the door").
BY_SPAN = (0.45, 0.80)
#: Shortest run of one mouth class that counts as shown, frames (30 ms).
MIN_RUN_FRAMES = 3


def class_runs(weights: npt.NDArray[np.float64]) -> list[tuple[int, int, int]]:
    """Runs ``(first, stop, class)`` of the shown mouth class, closed shown as in
    :func:`score_track` (PP on top or PP >= 0.5); runs shorter than :data:`MIN_RUN_FRAMES` are
    left out, except closures (a lip closure of 10-20 ms is seen)."""
    top = np.argmax(weights, axis=1)
    cls = np.asarray(MOUTH_CLASS_OF, np.int64)[top]
    closed_class = MOUTH_CLASS_OF[_PP]
    cls = np.where(weights[:, _PP] >= 0.5, closed_class, cls)
    out = []
    start = 0
    for i in range(1, len(cls) + 1):
        if i == len(cls) or cls[i] != cls[start]:
            c = int(cls[start])
            if i - start >= MIN_RUN_FRAMES or c == closed_class:
                out.append((start, i, c))
            start = i
    return out


def anchors_in_order(weights: npt.NDArray[np.float64], anchors: tuple[str, ...]) -> bool:
    """Whether the track shows the anchor mouth classes in order (other runs may come between)."""
    want = [MOUTH_CLASSES.index(a) for a in anchors]
    k = 0
    for _, _, c in class_runs(weights):
        if k < len(want) and c == want[k]:
            k += 1
    return k == len(want)


def closures(weights: npt.NDArray[np.float64]) -> list[tuple[float, float]]:
    """Stretches ``(start_s, end_s)`` where the lips are shown closed."""
    closed_class = MOUTH_CLASS_OF[_PP]
    return [
        (a / FRAME_RATE_HZ, b / FRAME_RATE_HZ)
        for a, b, c in class_runs(weights)
        if c == closed_class
    ]


def sounding_span(envelope_db: npt.NDArray[np.float64]) -> tuple[float, float]:
    """First and last envelope frame within 35 dB of the loudest, seconds."""
    idx = np.flatnonzero(envelope_db > envelope_db.max() - 35.0)
    if not len(idx):
        return 0.0, 0.0
    return idx[0] / FRAME_RATE_HZ, idx[-1] / FRAME_RATE_HZ


def closes_in_by(weights: npt.NDArray[np.float64], envelope_db: npt.NDArray[np.float64]) -> bool:
    """Whether a lip closure's middle lies where "by" is (:data:`BY_SPAN` of the sounding span)."""
    start, end = sounding_span(envelope_db)
    lo, hi = start + BY_SPAN[0] * (end - start), start + BY_SPAN[1] * (end - start)
    return any(lo <= (a + b) / 2 <= hi for a, b in closures(weights))
