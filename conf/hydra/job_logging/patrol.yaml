# The run's messages: warnings and errors on stderr as they are; everything, time-stamped, in <run dir>/train.log.
version: 1
formatters:
  console:
    format: "%(message)s"
  file:
    format: "[%(asctime)s] %(message)s"
handlers:
  console:  # warnings and errors; the run's start and end lines are printed on stdout by the CLI itself
    class: logging.StreamHandler
    formatter: console
    stream: ext://sys.stderr
    level: WARNING
  file:
    class: logging.FileHandler
    formatter: file
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
root:
  level: INFO
  handlers: [console, file]
disable_existing_loggers: false
