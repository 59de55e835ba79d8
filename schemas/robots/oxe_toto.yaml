# Open X-Embodiment: TOTO benchmark (Franka Panda, scooping / pouring), RLDS `toto` 0.1.0,
# read by converters/oxe.py (RLDS TFRecord shards, or a LeRobot port of the same data).
# Key layout (OXE standardized version, as used by the Octo / OpenVLA loaders): steps/observation/
# state (7) joint angles, steps/observation/image (480x640 JPEG), steps/observation/
# natural_language_instruction, steps/action/{world_vector (3), rotation_delta (3),
# open_gripper (bool), terminate_episode}. Verified against those loaders' transforms, not
# against a downloaded features.json.
robot: oxe_toto
description: OXE TOTO, Franka Panda 7-DoF, joint-angle state, end-effector delta actions
instance_id: 100
converter: oxe
# OXE overview sheet lists TOTO at 30 Hz (not re-checked against the shards; LeRobot ports use their own fps).
fps: 30
slot_schema_version: 1

state:
  # 7 joint angles in rad (Franka joint order J1..J7 = canonical arm joints 0..6).
  - name: arm
    sources: [{field: steps/observation/state, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # No gripper state is recorded.

# Actions are end-effector deltas (world_vector / rotation_delta): not joint targets, so the
# joint action slots stay masked. action/open_gripper exists, but whether TOTO's tool is an
# actuated gripper during scooping / pouring is not established: gripper_0 stays masked.
action: []

views:
  # The single external camera.
  - {camera: image, source: steps/observation/image, role: third_person, modality: rgb}
