"""The grasp strategy: sequences of motions with typed results (thesis chapter 5)."""
