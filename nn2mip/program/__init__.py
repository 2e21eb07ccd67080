"""Programs (see :mod:`nn2mip.program.horizon`)."""

from nn2mip.program.horizon import NetworkProgram, Program, Solution, compile_program, safe_name, write_model

__all__ = ["compile_program", "Program", "NetworkProgram", "Solution", "write_model", "safe_name"]
