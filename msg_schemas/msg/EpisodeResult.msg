# One finished episode on one env slot, for the level it actually ran.
builtin_interfaces/Time stamp
# Student role: protagonist or antagonist.
string role
uint32 slot
# Episode counter of this slot.
uint64 episode_index
# Simulator step counter (StateBatch.seq) at which the episode ended.
uint64 end_seq
Level level
# Undiscounted sum of environment rewards.
float64 episode_return
uint32 length
bool terminated
bool truncated
# Ended by a numerical fault; the return is not a real return and teachers ignore it.
bool fault
# True when the value-based scores below were computed (by the policy node).
bool scored
# mean |GAE| (PLR, eq. 5), mean max(GAE, 0), mean V(s_t) in return units.
float64 l1_value_loss
float64 positive_value_loss
float64 mean_value
# Run this message belongs to (run.json run_id); receivers count and drop another run's.
string run_id
# Index of the simulator process of the role that produced it (0 .. simulators - 1).
uint32 simulator
# Restart generation of the simulator process that ran the episode: its start time in ms since
# the Unix epoch (a restarted simulator has a larger one). With slot and episode_index it is the
# episode's key, unique within a run across restarts (ued_ros.core.episodes.episode_key).
uint64 generation
