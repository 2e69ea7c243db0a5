"""``tube-arrange``: arrange the racks from a terminal, with a progress bar; Ctrl-C cancels safely.

Uses the action ``/tube_exec/arrange_action``. Exit codes: 0 arranged, 1 the job failed (the reason
is printed), 2 bad usage or no executive reachable.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

__all__ = ["main", "progress_line"]


def progress_line(phase: str, move_index: int, n_moves: int, n_replans: int, message: str, width: int = 24) -> str:
    """One line of progress, e.g. ``[#########...............] move 4/11 execute  (re-plans 1) msg``."""
    done = max(0, move_index) if n_moves else 0
    filled = int(width * done / n_moves) if n_moves else 0
    bar = "#" * filled + "." * (width - filled)
    where = f"move {move_index + 1}/{n_moves}" if move_index >= 0 and n_moves else " " * 10
    replans = f" (re-plans {n_replans})" if n_replans else ""
    return f"[{bar}] {where} {phase:<9}{replans} {message}"[:160]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tube-arrange", description=__doc__.splitlines()[0])
    parser.add_argument("goal_pattern", help="rows of goal characters (';' between rows), a pattern name, or from_rack")
    parser.add_argument("--arm", default="both", choices=("both", "left", "right"), help="arm policy")
    parser.add_argument("--dry-run", action="store_true", help="plan only; nothing moves")
    parser.add_argument("--wait", type=float, default=10.0, help="seconds to wait for the executive [s]")
    args = parser.parse_args(argv)

    import actionlib
    import rospy
    from tube_arrange.msg import ArrangeAction, ArrangeGoal

    rospy.init_node("tube_arrange_cli", anonymous=True, disable_signals=True)
    client = actionlib.SimpleActionClient("/tube_exec/arrange_action", ArrangeAction)
    if not client.wait_for_server(rospy.Duration(args.wait)):
        print("tube-arrange: no executive answers on /tube_exec/arrange_action (is tube-bringup running?)",
              file=sys.stderr)
        return 2
    tty = sys.stdout.isatty()

    def on_feedback(fb) -> None:
        line = progress_line(fb.phase, fb.move_index, fb.n_moves, fb.n_replans, fb.message)
        sys.stdout.write(("\r\033[K" + line) if tty else line + "\n")
        sys.stdout.flush()

    # Ctrl-C sets a flag that the wait loop checks, rather than relying on a KeyboardInterrupt
    # reaching this loop through rospy/actionlib code (once, in a full test run, Ctrl-C during the
    # first move did not cancel and the job ran to the end; the cause was not found). The handler
    # is installed even where SIGINT was ignored at start, so Ctrl-C always cancels.
    interrupted = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: interrupted.set())
    client.send_goal(ArrangeGoal(goal_pattern=args.goal_pattern, arm_policy=args.arm, dry_run=args.dry_run),
                     feedback_cb=on_feedback)
    while not client.wait_for_result(rospy.Duration(0.2)):
        if interrupted.is_set():
            print("\ntube-arrange: cancelling; the robot stops safely ...", file=sys.stderr)
            client.cancel_goal()
            client.wait_for_result(rospy.Duration(60.0))
            break
    res = client.get_result()
    if tty:
        sys.stdout.write("\n")
    if res is None:
        print("tube-arrange: no result from the executive", file=sys.stderr)
        return 2
    print(f"{'arranged' if res.success else 'FAILED'}: {res.message}")
    print(f"moves {res.n_moves}, re-plans {res.n_replans}, faults {list(res.faults) or 'none'}, "
          f"{res.elapsed_s:.1f} s")
    if res.final_state_yaml:
        print(res.final_state_yaml.rstrip())
    time.sleep(0.05)
    return 0 if res.success else 1


if __name__ == "__main__":
    sys.exit(main())
