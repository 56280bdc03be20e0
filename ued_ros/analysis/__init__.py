"""Analysis of finished runs: rollouts that write result files, statistics, tables, figures,
report and diagnoses (SFL's, sfl_diagnosis)."""
