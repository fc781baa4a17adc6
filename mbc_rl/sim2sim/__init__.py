"""Sim-to-sim: the exported controller (controller.onnx / controller.pt + controller.json) walking in plain C MuJoCo
on the project's Go2 MJCF, with nothing taken from the MuJoCo-Warp env (issue #27).

    python -m mbc_rl.sim2sim --controller DIR --terrain stairs --mode off --num-robots 16 --duration 20s --out DIR

contract.py   controller.json -> the numbers (PD, delay, scales, grid), checked against the MJCF's joints
policy.py     the network through onnxruntime (or TorchScript)
courses.py    box courses along +x (vertical risers): stairs, stairs_down, discrete, gap, pit, pillars, flat
scene.py      robots side by side in lanes (no robot-robot contacts) on one course, as one MjModel
observe.py    proprio, history, heading command from the C MuJoCo state
heightmap.py  the height map ray-cast with mj_multiRay on the documented grid, with the optional Table-4 noise
pd.py         the PD law with the action delay
worker.py     one shard of robots for a whole rollout (one process per core)
cli.py        the command line: shards, metrics (mbc_rl.metrics), play.py's JSON and PNG
"""
