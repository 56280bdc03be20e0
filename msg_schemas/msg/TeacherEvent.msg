# Something a teacher did: insert, reject, evict, replay, new, edit, generator_update, regret...
builtin_interfaces/Time stamp
string algo
string kind
uint64 level_id
float64 value
string detail
# Run this message belongs to (run.json run_id); receivers count and drop another run's.
string run_id
