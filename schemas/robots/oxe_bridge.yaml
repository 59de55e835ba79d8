# Open X-Embodiment: BridgeData V2 (WidowX 250, 6-DoF + parallel gripper), RLDS `bridge_dataset`
# 1.0.0 (the release the Octo / OpenVLA loaders read; ../shared/data/real/rlds_bridge/ is a
# 25-episode debug copy of it), read by converters/oxe.py.
# Key layout (checked against the real features.json): steps/observation/state (7),
# steps/observation/image_0 .. image_3 (JPEG; 256x256 in the release, 64x64 in the debug copy),
# steps/action (7), steps/language_instruction (text), steps/language_embedding (512),
# is_first / is_last / is_terminal / reward / discount, episode_metadata/{file_path,
# episode_id, has_image_0..3, has_language}. features.json describes state as "7x joint angles,
# 2x gripper, 1x door angle": a copy-pasted template that does not fit 7 values. The state is
# the end-effector pose [x, y, z, roll, pitch, yaw] + gripper (the loaders read state[:6] as
# EEF_state and state[-1] as gripper_state); the action is an end-effector delta + gripper.
robot: oxe_bridge
description: OXE BridgeData V2, WidowX 250, end-effector state/actions (joints masked), gripper open ratio
instance_id: 114
converter: oxe
fps: 5  # BridgeData V2 is recorded at 5 Hz
slot_schema_version: 1

state:
  # No joint angles are recorded: arm slots stay masked (an eef pose is not a joint).
  # state[6]: gripper opening, 1 = open, falling towards 0 as it closes (the real shard: 1.0 at
  # the start of every episode, ~0.1 .. 0.6 once an object is held, following the action with a
  # lag; observed range 0.11 .. 1.007). As a closed ratio: 1 - x. Polarity verified per episode.
  - name: gripper
    sources: [{field: steps/observation/state, index: [6]}]
    slots: [gripper_0]
    unit: open_ratio
    conversion: {kind: closed_ratio, open: 1.0, closed: 0.0}
    verify_polarity_with: gripper

action:
  # action[6]: gripper command in [0, 1], 1 = open, 0 = close (the loaders binarize it with
  # 1 = open; the real shard steps 1 -> 0 when grasping). Closed ratio 1 - x.
  # action[:6] is an end-effector delta: joint action slots masked.
  - name: gripper
    sources: [{field: steps/action, index: [6]}]
    slots: [gripper_0]
    unit: open_ratio
    conversion: {kind: closed_ratio, open: 1.0, closed: 0.0}

views:
  # image_0: the fixed over-the-shoulder camera looking down at the table (the loaders' "primary"
  # view) = the registry's `overhead` ("fixed camera looking down on the workspace").
  - {camera: image_0, source: steps/observation/image_0, role: overhead, modality: rgb}
  # image_1: a camera whose pose was randomized between collection sessions = `third_person`
  # ("external camera with a free viewpoint"); the loaders' "secondary" view.
  - {camera: image_1, source: steps/observation/image_1, role: third_person, modality: rgb}
# Not mapped:
# - image_2: a second randomized external camera; `third_person` is taken (one camera per role).
# - image_3: the wrist camera, present only in part of BridgeData V2 (has_image_3) and blank
#   (all-zero frames) in the debug copy: mapping it would label black frames as `wrist` views.
# Episodes whose mapped camera holds only blank placeholder frames (has_image_1 false in the
# release) are quarantined by the converter (see converters/oxe.py, --blank-views).
