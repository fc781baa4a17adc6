"""The observation contract between the env, the agents and the controller (docs/DESIGN.md, "Observation groups"),
as plain constants: network modules and configs read it without importing the simulator (tests check it against
envs/legged_env.py, which writes the groups)."""

PROPRIO_DIM = 45  # o_t: ang vel, gravity, command, joint pos, joint vel, last action
NUM_ENV_PARAMS = 20  # e_t: mass, CoM, friction, motor strength x12, Kp, Kd, delay
PRIV_LIN_VEL = slice(0, 3)  # v_t inside `privileged`
PRIV_ENV = slice(3, 3 + NUM_ENV_PARAMS)  # e_t inside `privileged`

# the env's groups
PROPRIO = "proprio"
HISTORY = "proprio_history"
PRIVILEGED = "privileged"
HEIGHTMAP = "heightmap"

# the agents' groups, added by the runner (mbc_rl/agent_obs.py), never by the env
PERCEP_ACTION = "a_percep"  # perceptive mean action of t-1: the blind actor's and both critics' input
BLIND_ACTION = "a_blind"  # blind applied action of t-1 (zero after a reset): both critics' input
BLIND_ACTION_NOW = "a_blind_now"  # blind mean action of t: the perceptive actor's input
GATE = "percep_gate"  # I_t = [E(h_t) <= tau], stored with each perceptive sample for its penalty

BLIND_ACTOR_OBS = [PROPRIO, HISTORY, PRIVILEGED, PERCEP_ACTION]  # s_blind = [o_t, v_hat, e_t, a_percep]
PERCEP_ACTOR_OBS = [PROPRIO, HEIGHTMAP, BLIND_ACTION_NOW]  # s_percep = [o_t, h_t, a_blind]
CRITIC_OBS = [PROPRIO, PRIVILEGED, HEIGHTMAP, PERCEP_ACTION, BLIND_ACTION]  # s_critic = [o_t, v_t, e_t, h_t, a_p, a_b]
