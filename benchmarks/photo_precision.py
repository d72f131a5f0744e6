"""Do an encoder's descriptors carry over to photographs it was not trained on?

    python benchmarks/photo_precision.py PHOTO... [--encoders scrpriors runs/x/encoder.pt] [--pairs 48]

Match precision (as `pretrain-encoder` validates: the share of a view's cells whose most
similar cell in the other view is within 8 px of the true match) on homography-warped pairs
of 320x240 px, drawn from the scikit-image photographs that pre-training uses and from the
given image files (any format Pillow reads; scaled to a 512 px short side, the size of most
of scikit-image's). A large gap between the two says the encoder learnt its training
textures rather than local appearance in general.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from scrpriors.data.images import read_rgb
from scrpriors.data.synthetic.textures import PHOTOS, sample_photo
from scrpriors.nets.encoder import load_encoder
from scrpriors.nets.image_input import normalise
from scrpriors.pretrain.losses import match_precision
from scrpriors.pretrain.pairs import photo_pair
from scrpriors.runtime import inference_context

SIZE = (240, 320)
SHORT_SIDE = 512


def _read_photo(path: Path) -> np.ndarray:
    """(H, W, 3) float32 RGB in [0, 1], short side SHORT_SIDE."""
    try:
        image = Image.fromarray(read_rgb(path))
    except FileNotFoundError as error:
        raise SystemExit(str(error)) from error
    scale = SHORT_SIDE / min(image.size)
    image = image.resize((round(image.width * scale), round(image.height * scale)), Image.LANCZOS)
    return np.asarray(image, np.float32) / 255.0


def _precision(encoder: torch.nn.Module, photos: list[np.ndarray], pairs: int) -> float:
    rng = np.random.default_rng(0)
    values = []
    for i in range(pairs):
        pair = photo_pair(rng, SIZE, photos[i % len(photos)])
        images = torch.cat([normalise(pair.gray_a), normalise(pair.gray_b)]).float()
        with inference_context(torch.device("cpu")):
            features = encoder(images).float()
        matches = torch.from_numpy(pair.cells_a), torch.from_numpy(pair.pixels_b)
        values.append(float(match_precision(*features, *matches)))
    return 100 * float(np.mean(values))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("photos", type=Path, nargs="+", help="photographs the encoder was not trained on")
    parser.add_argument("--encoders", nargs="+", default=["scrpriors"], help="encoders to compare")
    parser.add_argument("--pairs", type=int, default=48, help="pairs per set of photographs")
    args = parser.parse_args()
    unseen = [_read_photo(path) for path in args.photos]
    seen = [sample_photo(name) for name in PHOTOS]
    print(f"{args.pairs} pairs per set; training photographs: {len(seen)}, others: {len(unseen)}\n")
    print("| encoder | training photographs % | other photographs % |")
    print("|---|---|---|")
    for source in args.encoders:
        encoder, _ = load_encoder(source)
        trained_on, others = (_precision(encoder, photos, args.pairs) for photos in (seen, unseen))
        print(f"| {source} | {trained_on:.1f} | {others:.1f} |")


if __name__ == "__main__":
    main()
