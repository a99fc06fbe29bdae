# posevox robot file: the KUKA LBR iiwa arm of pybullet_data (kuka_iiwa/model.urdf, the grasp
# extra) with posevox's generated parallel gripper on its flange, sized as a Schunk WSG 50
# (110 mm stroke). pybullet_data's kuka_with_gripper2.sdf carries a WSG 50 with pivoting
# fingers, in SDF; posevox reads URDFs, so the arm gets a parallel gripper of its own.
format: posevox-robot/1
name: kuka_iiwa
urdf: kuka_iiwa/model.urdf
urdf_root: pybullet_data
base_link: lbr_iiwa_link_0
# the hand pointing down, 0.55 m in front of the base
home_q_rad: [0.0, 0.5, 0.0, -1.6, 0.0, 1.04, 0.0]
gripper:
  name: kuka_iiwa_parallel_tcp
  generate:
    mount_link: lbr_iiwa_link_7
    mount: {xyz_m: [0.0, 0.0, 0.045], rpy_deg: [0.0, 0.0, 0.0]}   # the flange face
    opening_m: 0.11
    finger_length_m: 0.06
    palm_height_m: 0.07
  force: 35.0
cell: {xyz_b_m: [0.52, 0.70, -0.02], yaw_deg: -88.0}
