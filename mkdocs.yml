site_name: o3bench
site_description: Benchmark suite and leaderboard harness for offline safe reinforcement learning
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: sphinx
nav:
  - Home: index.md
  - Tasks: tasks.md
  - Parity: parity.md
  - Datasets: datasets.md
  - Behaviour zoo: zoo.md
  - Algorithms:
      - O3SRL: algorithms/o3srl.md
      - BC-All and BC-Safe: algorithms/bc.md
      - BCQ-Lag: algorithms/bcq_lag.md
      - FISOR: algorithms/fisor.md
      - CCAC: algorithms/ccac.md
      - CAPS: algorithms/caps.md
      - Le et al. 2019: algorithms/le2019.md
  - Suites and the grid: suites.md
  - Train once, evaluate at every limit: grid.md
  - Command line: cli.md
  - Running on a Ray cluster: cluster.md
  - Results and tables: leaderboard.md
  - Adding an algorithm: adding-an-algorithm.md
  - Testing: testing.md
  - Reliability: reliability.md
  - Performance: performance.md
  - Layout: architecture.md
  - API reference: api.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
