config:
  agent:
    actor_layer_norm: false
    actor_lr: 0.0003
    augment: true
    backup_entropy: true
    batch_size: 256
    critic_layer_norm: true
    critic_lr: 0.0003
    discount: 0.99
    encoder: conv
    encoder_kwargs: []
    ensemble_input: shared
    hidden:
    - 256
    - 256
    init_temperature: 1.0
    num_critics: 10
    num_min: 2
    target_entropy: null
    tau: 0.005
    temp_lr: 0.0003
    utd: 4
  env:
  - - action_mode
    - delta
  - - privileged
    - true
  reset:
    bc:
      augment: true
      batch_size: 256
      encoder: conv
      encoder_kwargs: []
      hidden:
      - 256
      - 256
      layer_norm: false
      lr: 0.0003
      normalize: true
      steps: 10000
    demos:
    - - valve
      - 160
    - - tpipe
      - 30
    - - football
      - 30
    oracle: true
    p_multi: 0.8
    pickup_steps: 70
    roll_steps: 20
  run:
    auto_reset: true
    envs_per_seed: 8
    episode_length: 100
    eval_episodes: 64
    eval_every: 8000
    goal_images: 400
    image_size: 64
    lanes:
    - - agent.init_temperature
      - - 0.1
        - 1.0
    online_capacity: 50000
    pixels: false
    prior_capacity: 0
    prior_fraction: 0.5
    reward: ground_truth
    scratch_seeds: 0
    seed: 0
    seed_batch: 0
    seeds: 8
    start_steps: 1000
    total_env_steps: 200000
    vice_terminal: absorbing
  task: reposition_valve
  vice:
    augment: true
    batch_size: 256
    cameras: null
    encoder: conv
    encoder_kwargs: []
    feature_dropout: 0.5
    grad_penalty: 10.0
    head_dropout: 0.1
    hidden:
    - 256
    - 256
    label_smoothing: 0.2
    lr: 0.0003
    mixup_alpha: 1.0
finetune_from: null
format: 2
init_transitions: null
prior: []
run_id: reposition_valve-5763de27b3
