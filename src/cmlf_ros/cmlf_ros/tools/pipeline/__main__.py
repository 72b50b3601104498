"""python -m cmlf_ros.tools.pipeline"""
import sys

from .cli import main

sys.exit(main())
