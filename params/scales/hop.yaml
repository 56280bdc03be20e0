# Scale "hop": the training preset of the Hopper study where policies should hop (issue 24),
# derived from Table 2 (params/scales/paper.yaml) by the rules below, written before its runs.
# The budget B (protagonist steps) is not here: the pilot (sweep scale "pilot", 300k steps)
# measures it (results/pilot_hop_300k/budget.md: 150k from the DR run at this schedule), and
# the study's sweep passes it as --steps. Values that depend on B say how.
/**/policy:
  ros__parameters:
    # Evaluation every 10k steps over 10 rollouts: the issue's pilot cadence (B is read off
    # this curve) and the paper's 10 rollouts (Table 2). 30 points over 300k.
    eval_interval: 10000
    eval_episodes: 10
    # A resumable run loses at most one evaluation interval.
    checkpoint_every: 10000
    # The replay buffer goes into every checkpoint: a study run outlasts a session, and a run
    # resumed without it learns from an empty buffer again (the pilot's 1/1 DR run was
    # resumed so at 40k). Cost: the buffer's rows as stored, ~60 MB per Hopper checkpoint at
    # a capacity of 1e6 (obs 11 + next-obs chain, action 3, reward, flags; float32).
    checkpoint_replay: true
    sac:
      # Update-to-data ratio 1, as Table 2 (16,000 updates per 16,000 steps), in phases of
      # 1,000 env steps then 1,000 updates (the cpu and paper presets' schedule), chosen by the
      # pilot (results/pilot_hop_300k, seed 0, 300k steps, an evaluation every 10k): at these
      # phases DR hopped from 140k on, all 17 evaluations 3,086-3,209 to 300k (transfer 3,176
      # on the default level); at one update after every step (CleanRL's and SB3's schedule)
      # it swung between 727 and 3,072 over the same span, 9 of 17 above 2,000 (transfer
      # 2,878; that run was resumed at 42,783 without its replay buffer: one seed, one
      # perturbation, but no sign that 1/1 settles). The phases were also the faster schedule
      # here (42.6 against 36.3 steps/s, two runs at once on one AMD EPYC). The 50k diagnosis
      # could not tell them apart (results/diagnosis_plr_robust_50k).
      update_interval: 1000
      updates_per_interval: 1000
      # Uniform-action warm-up: the cpu preset's 2,000 (0.7 % of 300k; Table 2 has none
      # stated; policy.yaml's 5,000 is 1.7 %). Kept equal to the diagnosis runs' so that the
      # schedule is the one change against them.
      learning_starts: 2000
# Teacher. Level buffer: big enough to hold what the curriculum finds, small enough that it
# fills and evicts within the run, so that PLR⊥'s curation acts (issue 24: at the cpu preset's
# 2,000 rows a 50k run filled 332 and never evicted; the paper's 10,000 rows over its ~5,760
# episodes never fill either, fill <= 0.44). Rule: capacity = the new levels a run of B steps
# makes at the 50k diagnosis's rate (~330 per 50k), halved: it fills near mid-run. For the
# 300k pilot: 330 x 6 / 2 ~ 1,000; for the study at B: 330 x B / 50k / 2 (the study's sweep
# sets it with --set teacher.algo_config.capacity=...). Episodes lengthen as the student
# learns to stand and hop, so the real count is lower and the buffer fills later.
/**/teacher:
  ros__parameters:
    algo_config:
      capacity: 1000
      # Replay from 50 stored levels on, as the cpu preset (2,000 x 0.025) and the diagnosis.
      min_fill_ratio: 0.05
      # sfl: a rebuild every 10k training steps; <= 16 x 2 x 200 = 6.4k scoring steps each:
      # at 300k, 30 rebuilds and at most 39 % of all steps scoring (every scoring rollout at
      # its full 200 steps, as once the student stands; early falls cut them short before);
      # K = 4 of 16 keeps K/N at the paper preset's 25 % (ued-ros sfl-cost --plan).
      rebuild_every: 10000
      num_levels: 16
      buffer_size: 4
/**/simulator:
  ros__parameters:
    scoring_max_steps: 200        # sfl scoring rollouts (Hopper's zero-action fall: ~141 steps)
