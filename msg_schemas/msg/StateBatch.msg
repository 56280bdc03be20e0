# Lockstep state of one group of env slots of a simulator (all slots unless the simulator's
# pipeline_groups > 1), answered by exactly one ActionBatch.

# Step counter of this group: the policy answers with ActionBatch.seq == seq.
uint64 seq
# First slot of the group: rows are slots first_slot .. first_slot + num_envs - 1.
uint32 first_slot
uint32 num_envs
uint32 obs_dim
# Observations to act on, row-major [num_envs x obs_dim]; after an episode end this is the
# reset observation of the next episode.
float32[] obs
# Results of step seq-1, one entry per slot (zeros at seq 0 / episode start).
float32[] reward
bool[] terminated
bool[] truncated
# True where the episode of step seq-1 ended because of a numerical fault (NaN/Inf, instability).
bool[] fault
# True where obs is the first observation of an episode (no transition leads into it).
bool[] episode_start
# True next observation of step seq-1 [num_envs x obs_dim]; equals obs unless the episode ended.
float32[] final_obs
# Level of the episode that obs belongs to, and whether students learn from it.
uint64[] level_id
bool[] learn
# Run this message belongs to (run.json run_id); receivers count and drop another run's.
string run_id
# Index of the simulator process of the role that produced it (0 .. simulators - 1).
uint32 simulator
# Restart generation of the simulator process (EpisodeResult.generation): a batch of another
# generation than the stream's last one starts the stream again (the simulator restarted).
uint64 generation
