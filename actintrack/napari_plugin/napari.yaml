name: actintrack
display_name: actintrack
contributions:
  commands:
    - id: actintrack.get_reader
      python_name: actintrack.napari_plugin._reader:napari_get_reader
      title: Open an actintrack process output folder
    - id: actintrack.process_widget
      python_name: actintrack.napari_plugin._widgets:ProcessWidget
      title: Trace filaments (actintrack process)
    - id: actintrack.review_widget
      python_name: actintrack.napari_plugin._widgets:ReviewWidget
      title: Review and correct traces (actintrack)
  readers:
    - command: actintrack.get_reader
      accepts_directories: true
      filename_patterns: ["*_meta.json", "*"]
  widgets:
    - command: actintrack.process_widget
      display_name: Trace filaments
    - command: actintrack.review_widget
      display_name: Review and correct
