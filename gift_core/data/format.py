"""Feature names of every gift dataset (LeRobot v3 format) and of the split stage's outputs."""

IMAGE_KEY = "observation.image"          # uint8 (H, W, 3) third-person camera
WRIST_KEY = "observation.wrist_image"    # uint8 (H, W, 3), only when the wrist camera is on
STATE_KEY = "observation.state"          # float32 (state_dim,)
ACTION_KEY = "action"                    # float32 (7,): EE delta xyz, rpy, gripper
FPS = 10                                 # control rate of every embedded benchmark

# split stage outputs (under paths.split_dir()):
MANIFEST = "manifest.json"               # {"train": [episode_index...], "eval": [...], "dataset": str, ...}
TRIPLES = "triples_{part}.jsonl"         # one row per episode: episode_index, task, instruction, first, last
FRAMES_DIR = "frames"                    # first/last PNGs named {episode_index:06d}_{first|last}.png
