# posevox grasp strategies (grasp-strategies/1) of the built-in black-and-white mug.
# Poses of the Panda's tool centre point (z: approach, y: closing) in the object frame, metres;
# rpy_deg: R = Rz(yaw) Ry(pitch) Rx(roll), fixed axes. The handle is a half loop in the
# object's xz plane at +x (13 mm tube), its outer part at (0.07, 0, 0.05); the rim (4 mm wall)
# is 41 mm from the axis at z = 0.095. The body is round about the object's origin and the
# handle's top is under the rim grasp's fingertips: the rim grasp held at every turn tried
# (0-180 degrees from the handle, the handle's own included, 3 attempts each), so it holds at
# any yaw about the origin.
# yaw: how the grasp depends on the object's yaw (grasp-strategies/1: symmetry 1 | n | any about
# axis_xy_m; a handle grasp's tolerance_deg is the largest yaw error of 10, 20, 30 degrees at
# which bench/grasp_budget.py --per-strategy lifted the object 10 times in 10; turns about the
# axis: bench/grasp_budget.py --turns).
format: grasp-strategies/1
object: mug
gripper: franka_panda_tcp
strategies:
- name: handle
  note: horizontally onto the outer part of the handle, from +x
  T_g2o: {xyz_m: [0.068, 0.0, 0.05], rpy_deg: [0, -90, 0]}
  T_pre2o: {xyz_m: [0.168, 0.0, 0.05], rpy_deg: [0, -90, 0]}
  yaw: {symmetry: 1, tolerance_deg: 0}
- name: rim
  note: from above onto the rim opposite the handle, one finger inside the mug
  T_g2o: {xyz_m: [-0.039, 0.0, 0.088], rpy_deg: [180, 0, 90]}
  T_pre2o: {xyz_m: [-0.039, 0.0, 0.188], rpy_deg: [180, 0, 90]}
  yaw: {symmetry: any, axis_xy_m: [0.0, 0.0]}
