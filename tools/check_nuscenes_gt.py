"""Golden LiDAR depth maps from the official nuscenes-devkit for the fixture tests/fixtures/nuscenes/.

Source: nuscenes-devkit (pip `nuscenes-devkit`, tested with 1.2.0) NuScenesExplorer.map_pointcloud_to_image
(min_dist 1.0: points strictly inside the image with a 1-pixel margin), pixels as int(u), int(v), a later
point overwriting an earlier one. For each key frame and camera it writes
tests/fixtures/nuscenes/golden/<image name>.npy: float32 (N, 3) rows (int u, int v, depth) in the devkit's
point order, which tests/nuscenes.rs compares with `dino-sd nuscenes-gt --min-dist 1 --pixel trunc`.

Regenerate the fixture and the golden files (from the repository root):
    cargo run --release -- synth --out tests/fixtures/nuscenes --samples 2 --seed 7 --size 160x96 \
        --azimuth-step 1 --no-depth
    tools/.venv/bin/python tools/check_nuscenes_gt.py
Needs: pip install --no-deps nuscenes-devkit pyquaternion; pip install matplotlib scikit-learn cachetools
(nuscenes/nuscenes.py imports them at module level).
"""
import os
import sys

import numpy as np
import nuscenes
from nuscenes.nuscenes import NuScenes

CAMERAS = ['CAM_FRONT', 'CAM_FRONT_LEFT', 'CAM_BACK_LEFT', 'CAM_BACK', 'CAM_BACK_RIGHT', 'CAM_FRONT_RIGHT']


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else 'tests/fixtures/nuscenes'
    nusc = NuScenes(version='v1.0-synth', dataroot=root, verbose=False)
    out = os.path.join(root, 'golden')
    os.makedirs(out, exist_ok=True)
    total = 0
    for sample in nusc.sample:
        lidar = sample['data']['LIDAR_TOP']
        for cam in CAMERAS:
            cam_token = sample['data'][cam]
            points, depths, _ = nusc.explorer.map_pointcloud_to_image(lidar, cam_token, min_dist=1.0)
            rows = np.stack([points[0].astype(int), points[1].astype(int), depths], axis=1).astype(np.float32)
            name = os.path.basename(nusc.get('sample_data', cam_token)['filename'])[:-4]
            np.save(os.path.join(out, name + '.npy'), rows)
            total += len(rows)
    print(f'nuscenes-devkit {getattr(nuscenes, "__version__", "1.2.0")}: {len(nusc.sample)} samples, '
          f'{total} projected points written to {out}')


if __name__ == '__main__':
    main()
