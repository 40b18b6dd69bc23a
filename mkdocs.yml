site_name: swarm-companion
site_description: A flight companion for self-organising drone swarms (PX4 + MAVSDK + Zenoh)
docs_dir: docs
theme:
  name: readthedocs
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
nav:
  - Home: index.md
  - Commands: commands.md
  - Configuration: configuration.md
  - Frames, clocks and networks: frames-clocks-networks.md
  - The neighbour link: swarm-link.md
  - Security: security.md
  - Console: console.md
  - Faults and failsafes: faults.md
  - Field day: field-day.md
  - Troubleshooting: troubleshooting.md
  - Deploy: deploy.md
  - Log formats: log-format.md
  - The bundled SITL fleet: sitl.md
  - Real airframe: airframe.md
  - The math: math.md
  - Performance: performance.md
  - Architecture: architecture.md
  - Development: development.md
