# posevox robot file: the Franka Emika Panda with its hand, on pybullet_data's URDF (the grasp
# extra). The tool frame panda_grasptarget: origin between the fingertips, 7 mm inside their
# ends, z out of the hand along the approach, y along the fingers' closing direction.
format: posevox-robot/1
name: franka_panda
urdf: franka_panda/panda.urdf
urdf_root: pybullet_data
base_link: panda_link0
tool_link: panda_grasptarget
# Franka's "ready" pose: arm raised, hand pointing down
home_q_rad: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
gripper:
  name: franka_panda_tcp        # the name strategy files taught with this hand record
  joints: [panda_finger_joint1, panda_finger_joint2]
  open: [0.04, 0.04]            # each finger's travel: an 8 cm opening
  closed: [0.0, 0.0]
  finger_links: [panda_leftfinger, panda_rightfinger]
  force: 35.0                   # N per finger (the hand: 70 N continuous for both)
# 20 cm beyond the bench's far edge, its x axis towards the bench: from there the Panda
# (0.855 m reach) reaches the bench's near edge from above (docs/grasping.md)
cell: {xyz_b_m: [0.52, 0.70, -0.02], yaw_deg: -88.0}
