site_name: irl-gym
site_description: Inverse reinforcement learning for Gymnasium — record demonstrations, learn rewards, train agents on them.
repo_name: irl-gym
docs_dir: docs
strict: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/weather-night
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/weather-sunny
        name: Light mode

exclude_docs: |
  gen_ref_pages.py
  gen_cli_page.py

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - gen-files:
      scripts:
        - docs/gen_ref_pages.py
        - docs/gen_cli_page.py
  - literate-nav:
      nav_file: SUMMARY.md
  - section-index
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # the docstrings name grouped parameters ("start, goal") and leave types to the signature
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: false
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: false
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - How the code is laid out: architecture.md
  - Imitation baselines: imitation.md
  - Scaling out on Ray: scaling.md
  - Algorithms:
      - algorithms/index.md
      - MaxEnt and MCE IRL (tabular): algorithms/maxent-tabular.md
      - Maximum margin planning: algorithms/mmp.md
      - Trajectory-level MaxEnt: algorithms/maxent-trajectory.md
      - Continuous IOC: algorithms/cioc.md
      - Trajectory adaptation: algorithms/adaptation.md
      - Trajectory transfer: algorithms/transfer.md
      - Behaviour cloning: algorithms/bc.md
      - DAgger: algorithms/dagger.md
      - GAIL and AIRL: algorithms/adversarial.md
      - SQIL: algorithms/sqil.md
      - Preference comparisons: algorithms/preferences.md
  - Domains:
      - Highway driving styles: domains/highway.md
      - Any Gymnasium env: domains/gymnasium.md
      - Classic control: domains/classic-control.md
      - Toy text (exact tabular): domains/toy-text.md
      - Box2D: domains/box2d.md
  - Experiments:
      - experiments/index.md
      - A style's size: experiments/style-size.md
      - The flagship across three SB3 seeds: experiments/flagship-seeds.md
      - The 10⁵-step flagship run: experiments/flagship-1e5.md
      - Seed variance: experiments/seed-variance.md
      - The evasive agent: experiments/evasive.md
      - MaxEnt at 10⁵ DQN steps: experiments/maxent-1e5.md
      - The 5·10⁴-step flagship run: experiments/flagship-5e4.md
      - SB3 and crashes: experiments/sb3-crashes.md
      - The planner: experiments/planner.md
      - Continuous IOC on highway-env: experiments/cioc-highway.md
      - Adaptation, transfer and BC: experiments/adaptation-transfer.md
      - Classic Gymnasium envs: experiments/any-env.md
      - Imitation baselines against imitation: experiments/imitation-baselines.md
  - Benchmarks: benchmarks.md
  - Command line: cli.md
  - API reference: reference/
