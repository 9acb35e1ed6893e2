"""3D boxes from labeled instances: a box per instance from its radar points, its mask's frustum and its class's
size prior (:mod:`caal.boxes.fit`), the priors (:mod:`caal.boxes.priors`) and KITTI-style average precision
(:mod:`caal.boxes.ap`)."""
