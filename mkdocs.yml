# API reference and the Markdown docs as one site: `make docs` builds it into site/
site_name: redins
site_description: Redundant, skewed-axis MEMS inertial navigation
docs_dir: docs
site_dir: site
strict: true
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Architecture: architecture.md
  - Geometry: geometry.md
  - Strapdown and Earth model: strapdown.md
  - Scenarios: scenarios.md
  - Simulator: simulator.md
  - Sensors: sensors.md
  - Aiding sensors: aiding-sensors.md
  - Navigation chain: chain.md
  - Fusion and FDI: fusion-fdi.md
  - Aided filter: ekf.md
  - Wire formats: wire-formats.md
  - Outputs: outputs.md
  - Server and emulator: server.md
  - Real data: real-data.md
  - Evaluation: evaluation.md
  - Table 1 summary: table1-summary.md
  - Paper fit: paper-fit.md
  - Covariance analysis: covariance.md
  - API reference:
      - redins.core: api/core.md
      - redins.geometry: api/geometry.md
      - redins.io: api/io.md
      - redins.sensors: api/sensors.md
      - redins.sim: api/sim.md
      - redins.nav: api/nav.md
      - redins.outputs: api/outputs.md
      - redins.realtime: api/realtime.md
      - redins.evaluation: api/evaluation.md
      - redins.cli: api/cli.md
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_submodules: true
            show_source: false
            show_root_heading: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
