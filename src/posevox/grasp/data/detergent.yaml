# posevox grasp strategies (grasp-strategies/1) of the built-in detergent bottle.
# Poses of the Panda's tool centre point (z: approach, y: closing) in the object frame, metres;
# rpy_deg: R = Rz(yaw) Ry(pitch) Rx(roll), fixed axes. The handle loop lies in the object's xz
# plane at +x; its top is at (0.045, 0, 0.215), its front drops at x = 0.077. The bottle is
# not round and the handle is on one side: both grasps need the yaw.
# yaw: how the grasp depends on the object's yaw (grasp-strategies/1: symmetry 1 | n | any about
# axis_xy_m; a handle grasp's tolerance_deg is the largest yaw error of 10, 20, 30 degrees at
# which bench/grasp_budget.py --per-strategy lifted the object 10 times in 10; turns about the
# axis: bench/grasp_budget.py --turns).
format: grasp-strategies/1
object: detergent
gripper: franka_panda_tcp
strategies:
- name: handle_top
  note: from above onto the top of the handle loop, fingers across the 22 mm tube
  T_g2o: {xyz_m: [0.045, 0.0, 0.212], rpy_deg: [180, 0, 0]}
  T_pre2o: {xyz_m: [0.045, 0.0, 0.312], rpy_deg: [180, 0, 0]}
  yaw: {symmetry: 1, tolerance_deg: 20}
- name: handle_front
  note: horizontally onto the front of the handle, from +x (8 of 10 even at the true pose)
  T_g2o: {xyz_m: [0.074, 0.0, 0.14], rpy_deg: [0, -90, 0]}
  T_pre2o: {xyz_m: [0.174, 0.0, 0.14], rpy_deg: [0, -90, 0]}
  yaw: {symmetry: 1, tolerance_deg: 0}
