site_name: dicpipe
site_description: An open, scriptable Digital Image Correlation pipeline in Python
docs_dir: docs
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
nav:
  - Home: index.md
  - Conventions: conventions.md
  - Commands:
      - simulate: commands/simulate.md
      - correlate: commands/correlate.md
      - strain: commands/strain.md
      - score: commands/score.md
      - inspect: commands/inspect.md
      - export and plot: commands/export-plot.md
      - calibrate: commands/calibrate.md
      - maps: commands/maps.md
      - extensometer: commands/extensometer.md
      - profile: commands/profile.md
      - demo: commands/demo.md
      - batch: commands/batch.md
  - Methods:
      - Extended DIC: extended-dic.md
      - Backgrounds and seeds: failures.md
  - Results:
      - Accuracy and speed: accuracy.md
      - Defaults from the image: defaults.md
      - The paper's study: study.md
      - Real and external images: real-data.md
  - Running it:
      - Performance: performance.md
      - Threads and start-up: threads.md
      - On a cluster (Dask): cluster.md
      - Bad input and faults: faults.md
      - Dependencies: dependencies.md
