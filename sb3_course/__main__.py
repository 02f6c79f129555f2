"""``python -m sb3_course``: same as the ``sb3-course`` command."""

from sb3_course.launcher import main

if __name__ == "__main__":
    main()
