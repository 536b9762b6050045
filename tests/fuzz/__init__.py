"""The sanitizer fuzz harness of the generated C: fuzz_gimbal.c, built and run by run.py."""
