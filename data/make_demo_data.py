"""Make the bundled demo inputs procedurally (deterministic): run from the repo root.

demo_sky.exr     512 x 256 lat-long HDR sky (openexr preset): blue zenith, pale horizon,
                 brown ground, a sun of 2000 at azimuth +X / elevation 35 deg, and three
                 coloured landmarks on the horizon (red at +Z, green 30 deg towards +X,
                 blue 60 deg towards -X) so a mirrored or rotated cube map is obvious.
rock_height.png  256 x 256 16-bit tileable height field: running-bond bricks with
                 mortar grooves plus tileable rock noise (texbake's own Perlin).
"""

import numpy as np

from texbake.demo import rock, sky
from texbake.formats.image import write_image


if __name__ == "__main__":
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
                  "envmap": OpenEXR.ENVMAP_LATLONG}, {"RGB": sky().astype(np.float16)}).write("data/demo_sky.exr")
    write_image("data/rock_height.png", np.rint(rock() * 65535).astype(np.uint16)[..., None])
    print("wrote data/demo_sky.exr and data/rock_height.png")
