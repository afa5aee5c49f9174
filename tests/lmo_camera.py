"""The LINEMOD / LM-O camera (BOP's ``camera.json`` of lm and lmo), for tests that need a real camera
without reading ../shared/data: 640x480 pixels, K in pixels."""

import numpy as np

WIDTH, HEIGHT = 640, 480
K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
K.setflags(write=False)
