site_name: coopnav_env
site_description: PettingZoo environment for cooperative particle-filter localization of car-like robots without GPS or map
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Environment card: env.md
  - Tasks: tasks.md
  - Architecture: architecture.md
  - Strategies: strategies.md
  - Paper experiments: experiments.md
  - Training and arena:
      - Training: training.md
      - RLlib and clusters: rllib.md
      - Arena leaderboard (short_loop): arena/short_loop/leaderboard.md
      - Arena leaderboard (big_loop): arena/big_loop/leaderboard.md
      - Arena leaderboard (far_loop): arena/far_loop/leaderboard.md
  - Real data (MRCLAM): real-data.md
  - Benchmarks: benchmarks.md
  - API reference:
      - Overview: api/index.md
      - coopnav_env: api/coopnav_env.md
      - coopnav_env.filter: api/filter.md
      - coopnav_env.sim: api/sim.md
      - coopnav_env.nav: api/nav.md
      - coopnav_env.tasks: api/tasks.md
      - coopnav_env.mrclam: api/mrclam.md
      - baselines: api/baselines.md
      - training: api/training.md

# The results folders next to the pages (docs/arena, CSV and JSON) are data, not pages.
exclude_docs: |
  *.csv
  *.json

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # Read the sources statically (griffe): no import, so torch and pygame need not be installed.
            allow_inspection: false
            docstring_style: google
            docstring_options:
              # The project's docstrings name parameters in prose and tables as often as in Args sections;
              # these checks would turn every such docstring into a build error.
              warn_unknown_params: false
              warn_missing_types: false
            merge_init_into_class: true
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 2
            filters: ["!^_"]
