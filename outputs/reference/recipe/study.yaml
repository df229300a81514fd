# The robust recipe's ablation (outputs/reference/LEARNING.md, "A robust recipe"). From the
# repository root: python -m uav_torchrl.analysis.recipe outputs/reference/recipe/study.yaml --out outputs/reference/recipe
runs_root: outputs/reference/recipe/runs
worlds: 500
world_seed: 300000
rows:
- name: base
  setting: fast preset, clean learning (td3)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast]' trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: dist
  setting: + disturbed learning (σ 15 / 15 m/s, 7.5°/s)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,disturbed_learning]' trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist
  setting: + randomised worlds (density U(0.1, 0.5), moving share U(0, 1)) + disturbed learning
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97
  setting: randomised + disturbed, γ 0.97
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_w256
  setting: randomised + disturbed, hidden 256 × 256
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' 'network.hidden=[256,256]' trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_rc50
  setting: randomised + disturbed, γ 0.97, crash reward −50
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 env.world.reward_crash=-50 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g99_rc50
  setting: randomised + disturbed, γ 0.99, crash reward −50
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.99 env.world.reward_crash=-50 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: sac_rand_dist_g97
  setting: randomised + disturbed, γ 0.97, SAC
  command: python -m uav_torchrl.train +experiment=sac '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln
  setting: randomised + disturbed, γ 0.97, LayerNorm critic
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_s80
  setting: 'diagnostic, not a candidate: rand_dist_g97 with an 80 m sensor, learnt and flown (the report''s world senses 40 m)'
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 env.world.sensor_range=80 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: dagger
  setting: 'DAgger from the planner: 5 rounds of 256 randomised, disturbed worlds, 256 × 256 student (one seed)'
  command: python -m uav_torchrl.imitation --out DIR --seed K
  seeds:
  - 0
- name: dagger_sensor_h4
  setting: 'DAgger from the planner told only what the sensor shows (knowledge sensor), a student of 4 frames: 5 rounds of 256 randomised, disturbed worlds, 256 × 256 student (one seed)'
  command: python -m uav_torchrl.imitation --out DIR --seed K --knowledge sensor --world observation_history=4
  seeds:
  - 0
- name: sb3_sac
  setting: 'the yardstick: stable-baselines3 SAC, every default, 30 k steps of one clean world'
  command: python -m uav_torchrl.analysis.sb3_reference --out DIR --steps 30000 --seed K --observation-encoding relative
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_fov177
  setting: 'diagnostic, not a candidate: the recipe with a ±177° sensor of 60 rays, learnt and flown (the report''s world senses ±45° with 30 rays)'
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 env.world.sensor_half_angle_deg=177 env.world.num_rays=60 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h2
  setting: rand_dist_g97_ln + 2 observation frames
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=2 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3
  setting: rand_dist_g97_ln + 3 observation frames
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h5
  setting: rand_dist_g97_ln + 5 observation frames
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=5 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_w256
  setting: rand_dist_g97_ln_h3 + 256 × 256 networks
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 'network.hidden=[256,256]' trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_f1m
  setting: rand_dist_g97_ln_h3, 1 M frames
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 trainer.max_frames=1000000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: sac_rand_dist_g97_h3
  setting: sac_rand_dist_g97 + 3 observation frames
  command: python -m uav_torchrl.train +experiment=sac '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 env.world.observation_history=3 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h4
  setting: rand_dist_g97_ln + 4 observation frames
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=4 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_d06
  setting: rand_dist_g97_ln_h3, learning density U(0.1, 0.6)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 'env.world.threat_density_range=[0.1,0.6]' trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n2
  setting: rand_dist_g97_ln_h3 + 2-step TD targets
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=2 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3
  setting: rand_dist_g97_ln_h3 + 3-step TD targets
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
  - 3
  - 4
  - 5
- name: rand_dist_g97_ln_h3_n5
  setting: rand_dist_g97_ln_h3 + 5-step TD targets
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=5 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3_utd2
  setting: rand_dist_g97_ln_h3_n3, twice the updates (one per 8 frames)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 trainer.utd_ratio=0.125 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3_b512
  setting: rand_dist_g97_ln_h3_n3, mini-batches of 512
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 algo.batch_size=512 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3_f500k_u32
  setting: rand_dist_g97_ln_h3_n3, 500 k frames at half the update ratio (the same 16 k updates on twice the data)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 trainer.utd_ratio=0.03125 trainer.max_frames=500000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3_u32
  setting: rand_dist_g97_ln_h3_n3, half the updates (one per 32 frames)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 trainer.utd_ratio=0.03125 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3_sig02
  setting: rand_dist_g97_ln_h3_n3, exploration noise σ 0.2 (0.1)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 exploration.gaussian_sigma=0.2 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3_sig005
  setting: rand_dist_g97_ln_h3_n3, exploration noise σ 0.05 (0.1)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 exploration.gaussian_sigma=0.05 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3_d0305
  setting: rand_dist_g97_ln_h3_n3, learning density U(0.3, 0.5)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 'env.world.threat_density_range=[0.3,0.5]' trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3_aln
  setting: rand_dist_g97_ln_h3_n3 + LayerNorm actor
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 network.actor_layer_norm=true trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h4_n3
  setting: rand_dist_g97_ln_h3_n3 with 4 observation frames
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
  - 3
  - 4
  - 5
  - 6
  - 7
  - 8
- name: rand_dist_g97_ln_h5_n3
  setting: rand_dist_g97_ln_h3_n3 with 5 observation frames
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=5 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h4_n3_rc50
  setting: rand_dist_g97_ln_h4_n3 (robust) with crash reward −50 (paper −10)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 env.world.reward_crash=-50 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
  - 3
  - 4
  - 5
  - 6
  - 7
  - 8
- name: rand_dist_g97_ln_h4_n3_rc100
  setting: rand_dist_g97_ln_h4_n3 (robust) with crash reward −100
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 env.world.reward_crash=-100 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g98_ln_h4_n3
  setting: rand_dist_g97_ln_h4_n3 (robust) with γ 0.98
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.98 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g99_ln_h4_n3
  setting: rand_dist_g97_ln_h4_n3 (robust) with γ 0.99
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.99 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
  - 3
  - 4
  - 5
- name: rand_dist_g97_ln_h4_n3_w256
  setting: rand_dist_g97_ln_h4_n3 (robust) with 256 × 256 networks
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 'network.hidden=[256,256]' trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h4_n3_rb0
  setting: rand_dist_g97_ln_h4_n3 (robust) without the speed term r_B of eq. (5) (reward weights 0.3, 0, 0.15, 0.15; paper 0.3, 0.4, 0.15, 0.15)
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 'env.world.reward_weights=[0.3,0.0,0.15,0.15]' trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h4_n3_teacher25
  setting: rand_dist_g97_ln_h4_n3 (robust) with the planner (64 × 40, knows the world) flying 64 of the 256 collector worlds, its transitions in the replay
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 exploration.teacher_share=0.25 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h4_n3_teacher25_bc5
  setting: rand_dist_g97_ln_h4_n3_teacher25 + Q-filtered behaviour cloning of the teacher's transitions, weight 5
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 exploration.teacher_share=0.25 exploration.teacher_bc_weight=5 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: tqc_rand_dist_g97_ln_h4_n3
  setting: rand_dist_g97_ln_h4_n3 (robust) with TQC (5 distributional critics of 25 quantiles, 2 dropped per critic) instead of TD3
  command: python -m uav_torchrl.train +experiment=tqc '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true algo.n_steps=3 env.world.observation_history=4 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h4_n3_median3
  setting: the median action of 3 rand_dist_g97_ln_h4_n3 (robust) policies, ensemble K of seeds 3K, 3K+1, 3K+2 (PolicyEnsemble)
  command: python -m uav_torchrl.pipeline.ensemble --out DIR/policy.pt outputs/reference/recipe/runs/rand_dist_g97_ln_h4_n3_s{3K,3K+1,3K+2}/policy.pt
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g99_ln_h4_n3_median3
  setting: the median action of 3 rand_dist_g99_ln_h4_n3 policies, ensemble K of seeds 3K, 3K+1, 3K+2
  command: python -m uav_torchrl.pipeline.ensemble --out DIR/policy.pt outputs/reference/recipe/runs/rand_dist_g99_ln_h4_n3_s{3K,3K+1,3K+2}/policy.pt
  seeds:
  - 0
  - 1
- name: rand_dist_g97_ln_h3_n3_median3
  setting: the median action of 3 rand_dist_g97_ln_h3_n3 policies, ensemble K of seeds 3K, 3K+1, 3K+2
  command: python -m uav_torchrl.pipeline.ensemble --out DIR/policy.pt outputs/reference/recipe/runs/rand_dist_g97_ln_h3_n3_s{3K,3K+1,3K+2}/policy.pt
  seeds:
  - 0
  - 1
- name: rand_dist_g97_ln_h4_n3_rc50_median3
  setting: the median action of 3 rand_dist_g97_ln_h4_n3_rc50 policies (crash reward −50), ensemble K of seeds 3K, 3K+1, 3K+2
  command: python -m uav_torchrl.pipeline.ensemble --out DIR/policy.pt outputs/reference/recipe/runs/rand_dist_g97_ln_h4_n3_rc50_s{3K,3K+1,3K+2}/policy.pt
  seeds:
  - 0
  - 1
  - 2
- name: rand_dist_g97_ln_h3_n3_fov177
  setting: 'diagnostic, not a candidate: rand_dist_g97_ln_h3_n3 with a ±177° sensor of 60 rays, learnt and flown (the report''s world senses ±45° with 30 rays)'
  command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds,disturbed_learning]' algo.gamma=0.97 network.critic_layer_norm=true env.world.observation_history=3 algo.n_steps=3 env.world.sensor_half_angle_deg=177 env.world.num_rays=60 trainer.max_frames=250000 trainer.learning_episodes=100000 trainer.exploiting_episodes=0 seed=K
  seeds:
  - 0
  - 1
  - 2
