# posevox grasp strategies (grasp-strategies/1) of the built-in water ladle (dipper).
# Poses of the Panda's tool centre point (z: approach, y: closing) in the object frame, metres;
# rpy_deg: R = Rz(yaw) Ry(pitch) Rx(roll), fixed axes. The handle is a straight 20 mm tube
# from (0.05, 0, 0.072) to (0.13, 0, 0.096) along +x; the cup's rim (3 mm wall) is 58 mm
# from the axis at z = 0.085. The cup is round about the object's origin, but the handle leaves
# its rim at +x: a rim grasp held at every turn of the cup 15-180 degrees from the handle and
# failed on it (3 attempts per turn), so the rim grasp opposite the handle keeps a tolerance of
# 150 degrees, not `any`.
# yaw: how the grasp depends on the object's yaw (grasp-strategies/1: symmetry 1 | n | any about
# axis_xy_m; a handle grasp's tolerance_deg is the largest yaw error of 10, 20, 30 degrees at
# which bench/grasp_budget.py --per-strategy lifted the object 10 times in 10; turns about the
# axis: bench/grasp_budget.py --turns).
format: grasp-strategies/1
object: ladle
gripper: franka_panda_tcp
strategies:
- name: handle
  note: from above onto the middle of the handle, fingers across it
  T_g2o: {xyz_m: [0.09, 0.0, 0.082], rpy_deg: [180, 0, 0]}
  T_pre2o: {xyz_m: [0.09, 0.0, 0.182], rpy_deg: [180, 0, 0]}
  yaw: {symmetry: 1, tolerance_deg: 20}
- name: rim
  note: from above onto the rim opposite the handle, one finger inside the cup
  T_g2o: {xyz_m: [-0.0565, 0.0, 0.078], rpy_deg: [180, 0, 90]}
  T_pre2o: {xyz_m: [-0.0565, 0.0, 0.178], rpy_deg: [180, 0, 90]}
  yaw: {symmetry: 1, axis_xy_m: [0.0, 0.0], tolerance_deg: 150}
