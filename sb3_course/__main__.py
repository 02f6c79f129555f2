"""``python -m sb3_course``: same as the ``sb3-course`` command."""

from sb3_course.cli import main

if __name__ == "__main__":
    main()
