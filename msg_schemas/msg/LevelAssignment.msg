# A level for one episode of one env slot of one student.
# Published by the teacher on level_assignment (the next level a slot must run) and by the
# simulator on level_request (a slot needs a level for episode_index; level is the one the slot
# has just started).
builtin_interfaces/Time stamp
# Student role: protagonist or antagonist.
string role
uint32 slot
# The slot's episode counter this level is for (the simulator applies it only to that episode).
uint64 episode_index
# Random id of the simulator process instance (a restarted simulator has a new one).
uint32 instance
# The teacher's current score (or regret) of the level; NaN if unscored.
float64 score
Level level
# Run this message belongs to (run.json run_id); receivers count and drop another run's.
string run_id
# Restart generation of the requesting simulator (EpisodeResult.generation); the level is for
# the episode (slot, generation, episode_index) and the teacher's records use that key.
uint64 generation
