# Open X-Embodiment: KAIST non-prehensile manipulation (Franka Panda, no gripper use), RLDS
# `kaist_nonprehensile_converted_externally_to_rlds`, read by converters/oxe.py.
# Key layout: steps/observation/state (21) = [7 joint positions, 7 joint velocities,
# 7 end-effector pose (xyz + quaternion)] (SPEC section 4; the OpenVLA loader reads state[-7:]
# as the pose, consistent with this), steps/observation/image (JPEG), steps/action (20) =
# end-effector delta + controller gains, steps/language_instruction. Not checked against a
# downloaded features.json.
robot: oxe_kaist_nonprehensile
description: OXE KAIST nonprehensile, Franka Panda 7-DoF (state[:7] positions), eef delta actions
instance_id: 105
converter: oxe
fps: 10  # OXE overview sheet: 10 Hz (unverified)
slot_schema_version: 1

state:
  # state[:7] joint positions in rad. state[7:14] are joint VELOCITIES: no slot has that meaning,
  # so they are not written (slots are positions; velocities would be a different physical value).
  - name: arm
    sources: [{field: steps/observation/state, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad

# Actions are end-effector deltas plus impedance gains: nothing maps to joint targets. No gripper.
action: []

views:
  - {camera: image, source: steps/observation/image, role: third_person, modality: rgb}
