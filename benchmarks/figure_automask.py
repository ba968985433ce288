"""The picture of `dicpipe correlate --auto-mask` on the muDIC dog-bone (docs/commands/correlate.md).

    python benchmarks/figure_automask.py /work/shared/realdata/mudic_tensile_dogbone docs/img/real/mudic_automask.png

Draws the reference image with the background that --auto-mask masks tinted, the outline drawn by
hand in tests/integration/test_automask.py in red, and prints the mask's fraction, bounding box,
its IoU with the hand outline and the seconds find_specimen took.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dicpipe.correlate.automask import find_specimen  # noqa: E402
from dicpipe.correlate.pipeline import CorrelateOptions  # noqa: E402
from dicpipe.correlate.roi import polygon_mask  # noqa: E402
from dicpipe.io.images import read_image  # noqa: E402
from tests.integration.test_automask import DOGBONE_OUTLINE  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("output", type=Path)
    args = parser.parse_args()
    import cv2

    reference = read_image(args.folder / "ut_151.tif").data
    deformed = read_image(args.folder / "ut_190.tif").data
    started = time.perf_counter()
    specimen, info = find_specimen(reference, deformed, CorrelateOptions())
    seconds = time.perf_counter() - started
    hand = polygon_mask(np.array(DOGBONE_OUTLINE, float), reference.shape)
    iou = np.count_nonzero(specimen & hand) / np.count_nonzero(specimen | hand)
    print(f"specimen {info['specimen_fraction']:.4f}, masked {info['masked_fraction']:.4f}, "
          f"box {info['bounding_box']}, IoU with the hand outline {iou:.4f}, find_specimen {seconds:.1f} s")
    picture = cv2.cvtColor(np.clip(reference, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    tint = picture.copy()
    tint[~specimen] = (200, 120, 40)  # masked background: blue
    picture = cv2.addWeighted(picture, 0.45, tint, 0.55, 0)
    outline = np.array(DOGBONE_OUTLINE, np.int32).reshape(-1, 1, 2)
    cv2.polylines(picture, [outline], True, (0, 0, 255), 3)
    small = cv2.resize(picture, (reference.shape[1] // 3, reference.shape[0] // 3), interpolation=cv2.INTER_AREA)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.output), small)
    print(args.output)


if __name__ == "__main__":
    main()
