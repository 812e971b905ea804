site_name: jmpc
site_description: Automatic synthesis of data-driven MPC controllers, in JAX
repo_name: jmpc
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  *.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - search.highlight
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: light mode}

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions: [docs/api/sphinx_roles.py:SphinxRoles]
            docstring_style: google
            docstring_options:
              ignore_init_summary: true
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            heading_level: 2

nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - Concepts: concepts.md
  - Guides:
      - Bring your own data and task: guides/own-data.md
      - Gymnasium and Minari: guides/gymnasium.md
      - brax and MJX environments: guides/brax.md
      - Tuning modes: guides/tuning-modes.md
      - Ensembles and multi-task: guides/ensembles-multitask.md
      - Risk-aware aggregation: guides/aggregation.md
      - Running on a Dask cluster: guides/dask.md
      - Running on a GPU: guides/gpu.md
      - Deploying a saved controller: guides/deploy.md
      - Reporting a tuning run: guides/report.md
      - Notebooks: guides/notebooks.md
  - Extending:
      - Overview and contract tests: extending/index.md
      - Add a model: extending/model.md
      - Add an objective: extending/objective.md
      - Add an optimizer: extending/optimizer.md
  - API reference:
      - Overview: api/index.md
      - jmpc: api/jmpc.md
      - jmpc.types: api/types.md
      - jmpc.data: api/data.md
      - jmpc.tasks: api/tasks.md
      - jmpc.benchmarks: api/benchmarks.md
      - jmpc.sysid: api/sysid.md
      - jmpc.costs: api/costs.md
      - jmpc.optim: api/optim.md
      - jmpc.control: api/control.md
      - jmpc.sim: api/sim.md
      - jmpc.parallel: api/parallel.md
      - jmpc.tune: api/tune.md
      - jmpc.runtime: api/runtime.md
      - jmpc.io and jmpc.errors: api/io.md
  - Results:
      - Overview: results/README.md
      - Design notes: design.md
      - Speed: results/speed.md
      - SysID (Table 5.1): results/sysid.md
      - SysID at the thesis budget (Table 5.1): results/sysid_thesis_budget.md
      - Optimizers (Table 5.2): results/optimizer_table.md
      - "Table 5.2: direct transcription on the half-cheetah MLP": results/optimizer_table_runs/halfcheetah_dt_h100_seed0/probe.md
      - "Table 5.2: direct transcription on a GPU, TF32": results/optimizer_table_runs/halfcheetah_dt_h100_seed0/gpu_precision.md
      - Half-cheetah end to end: results/halfcheetah.md
      - Half-cheetah seed 1 on an H200: results/halfcheetah_h200_s18/halfcheetah.md
      - Half-cheetah seed 2 on an H200: results/halfcheetah_h200_s24/halfcheetah.md
      - Half-cheetah seed 3 on an H200: results/halfcheetah_h200_s32/halfcheetah.md
      - Half-cheetah seed 4 tuned from four starts (CPU): results/halfcheetah_starts_s32/halfcheetah.md
      - Half-cheetah seed 4 from one start (CPU): results/halfcheetah_starts_s32/without_starts/halfcheetah.md
      - Half-cheetah seed 5 (CPU): results/halfcheetah_s33/seed5/halfcheetah.md
      - Half-cheetah seed 6 (CPU): results/halfcheetah_s33/seed6/halfcheetah.md
      - Half-cheetah seed 7 (H100, then CPU): results/halfcheetah_s33/seed7/halfcheetah.md
      - Half-cheetah seed 8 (CPU): results/halfcheetah_s33/seed8/halfcheetah.md
      - Half-cheetah seed 9 (CPU): results/halfcheetah_s33/seed9/halfcheetah.md
      - Half-cheetah seed 5, ensemble of 10 (H100, then CPU): results/halfcheetah_s34_ensemble/seed5/halfcheetah.md
      - Half-cheetah seed 6, ensemble of 10 (CPU): results/halfcheetah_s34_ensemble/seed6/halfcheetah.md
      - Half-cheetah Fig. 6.1 on an H200: results/halfcheetah_fig61_gpu/halfcheetah.md
      - "Half-cheetah: where the surrogate's choice fails": results/halfcheetah_surrogate/halfcheetah_surrogate.md
      - Surrogate vs true (Fig. 5.1): results/surrogate_fidelity.md
      - Tuning procedures (Fig. 5.2): results/tuning_modes.md
      - Offline RL, BCQ (Fig. 5.3): results/offline_rl.md
      - "Offline RL: BCQ against its training length": results/offline_rl_steps/offline_rl_steps.md
      - Ensembles and multi-task (Figs. 6.1, 6.2): results/ensemble_tasks.md
      - Multi-task, portfolio start (Fig. 6.2): results/ensemble_tasks_portfolio/ensemble_tasks.md
      - Multi-task, iLQR horizon tuned (Fig. 6.2): results/ensemble_tasks_horizon/ensemble_tasks.md
      - Multi-task, horizon tuned, portfolio start (Fig. 6.2): results/ensemble_tasks_horizon_portfolio/ensemble_tasks.md
      - Multi-task, horizon tuned, portfolio start, seed 1 (Fig. 6.2): results/ensemble_tasks_horizon_portfolio_s1/ensemble_tasks.md
      - Multi-task, median over members x goals, seed 0 (Fig. 6.2, session 31): results/fig62_aggregates/median_s0/ensemble_tasks.md
      - Multi-task, median, seed 1 (Fig. 6.2, session 31): results/fig62_aggregates/median_s1/ensemble_tasks.md
      - Multi-task, mean over members x goals, seed 0 (Fig. 6.2, session 31): results/fig62_aggregates/mean_s0/ensemble_tasks.md
      - Multi-task, mean, seed 1 (Fig. 6.2, session 31): results/fig62_aggregates/mean_s1/ensemble_tasks.md
      - Multi-task, nested median/worst (worst goal), seed 0 (Fig. 6.2, session 32): results/fig62_aggregates/median_worst_s0/ensemble_tasks.md
      - Multi-task, median/worst, seed 1 (Fig. 6.2, session 32): results/fig62_aggregates/median_worst_s1/ensemble_tasks.md
      - Rounding floor of the Fig. 6.2 controllers' true scores: results/fig62_aggregates/rounding.md
      - Fig. 6.2's yardstick between seeds (single-task runs against each other): results/fig62_aggregates/noise.md
      - Tuning-time scaling (Table 6.1): results/scaling.md
      - End-to-end tuning: results/tuning.md
      - Torque-limited pendulum: results/torque_pendulum.md
      - jmpc control defaults (half-cheetah): results/control_defaults.md
      - Needle insertion: needle.md
      - Needle results: results/needle.md
      - "Needle: perforations against the goal depth": results/needle_depth/needle_depth.md
      - Soft arm: softarm.md
      - Soft arm results: results/softarm.md
      - perf.py comparison (W1, W3, W4): results/perf_compare.md
      - perf.py comparison (W3): results/perf_compare_w3.md
      - CI time: results/ci.md
