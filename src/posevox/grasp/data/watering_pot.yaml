# posevox grasp strategies (grasp-strategies/1) of the built-in watering pot.
# Poses of the Panda's tool centre point (z: approach, y: closing) in the object frame, metres;
# rpy_deg: R = Rz(yaw) Ry(pitch) Rx(roll), fixed axes. The back handle is a half loop in the
# object's xz plane at -x (18 mm tube): its outer, vertical part is at (-0.095, 0, 0.085).
# yaw: how the grasp depends on the object's yaw (grasp-strategies/1: symmetry 1 | n | any about
# axis_xy_m; a handle grasp's tolerance_deg is the largest yaw error of 10, 20, 30 degrees at
# which bench/grasp_budget.py --per-strategy lifted the object 10 times in 10; turns about the
# axis: bench/grasp_budget.py --turns).
format: grasp-strategies/1
object: watering_pot
gripper: franka_panda_tcp
strategies:
- name: handle_top
  note: from above onto the upper bend of the handle, fingers across the tube
  T_g2o: {xyz_m: [-0.077, 0.0, 0.127], rpy_deg: [180, 0, 0]}
  T_pre2o: {xyz_m: [-0.077, 0.0, 0.227], rpy_deg: [180, 0, 0]}
  yaw: {symmetry: 1, tolerance_deg: 20}
- name: handle_back
  note: horizontally onto the outer part of the handle, from -x
  T_g2o: {xyz_m: [-0.092, 0.0, 0.085], rpy_deg: [0, 90, 0]}
  T_pre2o: {xyz_m: [-0.192, 0.0, 0.085], rpy_deg: [0, 90, 0]}
  yaw: {symmetry: 1, tolerance_deg: 0}
