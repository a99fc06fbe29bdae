# posevox robot file: the UFACTORY xArm6 arm of pybullet_data (xarm/xarm6_robot.urdf, the grasp
# extra) with posevox's generated parallel gripper on its flange, sized as the xArm Gripper
# (86 mm stroke). pybullet_data's xarm6_with_gripper.urdf has the real gripper, a four-bar
# linkage of six joints tied by <mimic> tags: PyBullet's joint tree cannot close the linkage,
# and under a grip its fingers turned away from parallel (docs/grasping.md).
format: posevox-robot/1
name: xarm6
urdf: xarm/xarm6_robot.urdf
urdf_root: pybullet_data
base_link: link_base
# the hand pointing down, 0.32 m in front of the base
home_q_rad: [0.0, -0.5, -0.5, 0.0, 1.0, 0.0]
gripper:
  name: xarm6_parallel_tcp
  generate:
    mount_link: link6
    opening_m: 0.085
    finger_length_m: 0.055
    palm_height_m: 0.07
  force: 35.0
# the xArm6 reaches 0.7 m: it stands 8 cm beyond the bench's far edge
cell: {xyz_b_m: [0.50, 0.58, -0.02], yaw_deg: -90.0}
