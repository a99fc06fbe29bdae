# posevox grasp strategies (grasp-strategies/1) of the built-in detergent bottle.
# Poses of the Panda's tool centre point (z: approach, y: closing) in the object frame, metres;
# rpy_deg: R = Rz(yaw) Ry(pitch) Rx(roll), fixed axes. The handle loop lies in the object's xz
# plane at +x; its top is at (0.045, 0, 0.215), its front drops at x = 0.077.
format: grasp-strategies/1
object: detergent
gripper: franka_panda_tcp
strategies:
- name: handle_top
  note: from above onto the top of the handle loop, fingers across the 22 mm tube
  T_g2o: {xyz_m: [0.045, 0.0, 0.212], rpy_deg: [180, 0, 0]}
  T_pre2o: {xyz_m: [0.045, 0.0, 0.312], rpy_deg: [180, 0, 0]}
- name: handle_front
  note: horizontally onto the front of the handle, from +x
  T_g2o: {xyz_m: [0.074, 0.0, 0.14], rpy_deg: [0, -90, 0]}
  T_pre2o: {xyz_m: [0.174, 0.0, 0.14], rpy_deg: [0, -90, 0]}
