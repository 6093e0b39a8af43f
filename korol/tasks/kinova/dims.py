"""Object and scene sizes of the Kinova tasks (metres); plain numbers, no simulator import.

Sized for the Panda parallel gripper on the Kinova3 arm (fingers open to 8 cm, pads 1.6 cm square;
the stock Robotiq85 stops 6 cm apart, ../shared/notes/robosuite-kinova.md).
"""

TABLE_TOP = 0.8  # world z of the table surface
FINGER_TRAVEL = 0.04  # Panda finger joint range (each finger): fully open is an 8 cm gap

TOY_HALF = (0.02, 0.02, 0.025)  # half extents of the toy (a green block)
FRAME_INNER_HALF = 0.07  # half side of the target frame's inner square
FRAME_BAR_HALF_WIDTH = 0.008
FRAME_HALF_HEIGHT = 0.0015

CUBE_HALF = 0.02  # half edge of the insertion cube
SORTER_HALF = 0.08  # half side of the shape sorter's square footprint
SORTER_HEIGHT = 0.08  # sorter top above the table
SORTER_HOLE_HALF = 0.029  # half side of the square hole: 9 mm clearance around the cube
SORTER_WALL = 0.008  # wall and lid thickness

TEAPOT_BODY_RADIUS = 0.045
TEAPOT_BODY_HALF_HEIGHT = 0.05
TEAPOT_HANDLE_RADIUS = 0.082  # body axis to the centre of the handle's vertical bar
TEAPOT_HANDLE_HALF = 0.008  # half thickness of the square handle bar
TEAPOT_HANDLE_HALF_HEIGHT = 0.03
