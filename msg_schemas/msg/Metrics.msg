# Named scalar metrics of a node (teacher state, training losses, throughput).
builtin_interfaces/Time stamp
# Publishing component, e.g. teacher/plr_robust or policy/protagonist.
string source
# Step counter the metrics refer to (env steps for the policy, episodes for the teacher).
uint64 step
string[] names
float64[] values
# Run this message belongs to (run.json run_id); receivers count and drop another run's.
string run_id
