# Actions for the env slots of one StateBatch, answering its seq.
uint64 seq
# First slot of the group answered (StateBatch.first_slot).
uint32 first_slot
uint32 num_envs
uint32 act_dim
# Row-major [num_envs x act_dim], in the environment's action units.
float32[] action
# Run this message belongs to (run.json run_id); receivers count and drop another run's.
string run_id
