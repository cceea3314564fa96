"""Tekkotsu's Controller menu (port 10020), as the simulated AIBO serves it (see docs/tekkotsu.md).

A model of Tekkotsu's ``Controller`` and ``ControlBase``: a tree of controls, a stack of the
controls the user has entered, and the text commands ControllerGUI sends. Each control keeps its
own hilights; a :class:`Server` is a ``BehaviorSwitchControl``: selecting it toggles a server
(``#`` before its name while it runs, ``-`` while a retained one is stopped) and it leaves the
stack at once, so the menu above it refreshes. What goes out on the wire is what ControllerGUI's
ControllerListener parses: ``push``, ``pop``, ``refresh`` blocks with the description line count,
``hello <count>``, ``stack_dump``, and the ``load``/``close`` of the servers' windows.
"""

from __future__ import annotations

import shlex
from collections.abc import Awaitable, Callable

import structlog

__all__ = ["Control", "Menu", "Server"]

_log = structlog.get_logger("bite.aibo.menu")
NULL_SLOT = "0\n0\n----------\n0\n\n"  # what Tekkotsu sends for an empty slot


class Control:
    """A menu entry (ControlBase): a name, a description, slots (None is a separator), hilights."""

    def __init__(self, name: str, description: str = "", slots: list[Control | None] | None = None) -> None:
        self.name = name
        self.description = description
        self.slots: list[Control | None] = slots if slots is not None else []
        self.hilights: list[int] = []

    def title(self) -> str:
        """The name as the menu shows it (a server adds its state prefix)."""
        return self.name

    def describe(self) -> str:
        """The description line(s) shown under the name."""
        return self.description

    def block(self) -> str:
        """The ``refresh`` block of this control, byte for byte as ControlBase::refresh writes it."""
        out = [f"refresh\n{self.title()}\n{len(self.slots)}\n"]
        for i, slot in enumerate(self.slots):
            if slot is None:
                out.append(NULL_SLOT)
                continue
            desc = slot.describe()
            hilit = 1 if i in self.hilights else 0
            out.append(f"{len(slot.slots)}\n{hilit}\n{slot.title()}\n{desc.count(chr(10))}\n{desc}\n")
        return "".join(out)

    def console_text(self) -> str:
        """The menu as the console (10001) prints it when no GUI is connected (ControlBase::refresh)."""
        digits = len(str(len(self.slots) - 1)) if len(self.slots) > 1 else 0
        out = [f"{self.title()}:\n"]
        for i, slot in enumerate(self.slots):
            if slot is None:
                out.append(" " * (2 + digits + 2) + "----------\n")
                continue
            mark = "**" if i in self.hilights else "  "
            out.append(f"{mark}{i:>{digits}}{'>' if slot.slots else '.'} {slot.title()}\n")
        if not self.slots:
            out.append("  Empty menu\n")
        return "".join(out)

    async def activate(self, menu: Menu) -> Control | None:
        """Entered: hilight the first slot and show the menu; stays on the stack."""
        self.hilight_first()
        menu.show(self)
        return self

    def deactivate(self) -> None:
        """Left: forget the hilights."""
        self.hilights.clear()

    def hilight_first(self) -> None:
        """Hilight the first real slot."""
        self.hilights = [i for i, s in enumerate(self.slots) if s is not None][:1]

    async def take_input(self, args: list[str], menu: Menu) -> Control | None:
        """Choose a slot by exact name, then name prefix (any case), then index; the rest goes down."""
        if not args:
            menu.show(self)
            return self
        choice = self._choose(args[0])
        if choice is None:
            _log.info("menu_invalid_input", control=self.name, input=args[0])
            menu.show(self)
            return self
        slot = self.slots[choice]
        assert slot is not None
        if len(args) > 1:
            return await slot.take_input(args[1:], menu)
        self.hilights = [choice]
        return await self.do_select(menu)

    def _choose(self, arg: str) -> int | None:
        exact = [i for i, s in enumerate(self.slots) if s is not None and s.name == arg]
        if len(exact) == 1:
            return exact[0]
        if not exact:
            low = arg.lower()
            prefix = [i for i, s in enumerate(self.slots) if s is not None and s.name.lower().startswith(low)]
            if len(prefix) == 1:
                return prefix[0]
        try:
            i = int(arg)
        except ValueError:
            return None
        return i if 0 <= i < len(self.slots) and self.slots[i] is not None else None

    async def do_select(self, menu: Menu) -> Control | None:
        """Select the hilighted slot(s): one is entered, several are each activated in turn."""
        if not self.hilights:
            return self
        chosen = [self.slots[i] for i in self.hilights if i < len(self.slots)]
        if len(self.hilights) == 1:
            return chosen[0] if chosen else self
        for slot in chosen:
            if slot is not None:
                await slot.activate(menu)
                slot.deactivate()
        return self

    def step(self, delta: int) -> Control:
        """``!next`` / ``!prev``: move the hilight by one real slot, wrapping."""
        n = len(self.slots)
        if n and any(s is not None for s in self.slots):
            if delta > 0:
                cur = (max(self.hilights) + 1) % n if self.hilights else 0
            else:
                cur = (min(self.hilights) - 1) % n if self.hilights else n - 1
            while self.slots[cur] is None:
                cur = (cur + delta) % n
            self.hilights = [cur]
        return self


class Server(Control):
    """A server the menu switches on and off (BehaviorSwitchControl around a TekkotsuMon behavior).

    ``start`` and ``stop`` are awaited when the item toggles; ``gui`` is the ``(class, instance)``
    announced with ``load`` once started and ``close`` once stopped (None: no window, as for the
    e-stop). The simulator owns the callables, so any module can put a server in the menu.
    """

    def __init__(
        self,
        name: str,
        description: str,
        start: Callable[[], Awaitable[None]],
        stop: Callable[[], Awaitable[None]],
        *,
        port: int = 0,
        gui: tuple[str, str] | None = None,
        klass: str = "",
        retained: bool = False,
        args: tuple[str, ...] = (),
    ) -> None:
        super().__init__(name, description)
        self._start, self._stop = start, stop
        self.port = port
        self.gui = gui
        self.klass = klass or name
        self.retained = retained
        self.args = args
        self.running = False
        self.announce: Callable[[str], None] = lambda text: None

    def title(self) -> str:
        if self.running:
            return "#" + self.name
        return "-" + self.name if self.retained else self.name

    def describe(self) -> str:
        return f"Class {self.klass}: {self.description}" if self.running else self.description

    async def activate(self, menu: Menu) -> Control | None:
        await self.toggle()
        return None  # leaves the stack at once: the menu above refreshes

    async def take_input(self, args: list[str], menu: Menu) -> Control | None:
        if not self.running:
            await self.turn_on()
        return None

    async def toggle(self) -> None:
        """Stop the server if it runs, else start it."""
        if self.running:
            await self.turn_off()
        else:
            await self.turn_on()

    async def turn_on(self) -> None:
        """Start the server and announce its window."""
        if self.running:
            return
        await self._start()
        self.running = True
        if self.gui is not None:
            quoted = "".join(f'"{a}" ' for a in self.args)
            self.announce(f"load\n{self.gui[0]}\n{self.gui[1]}\n{self.port}\n{quoted}\n")

    async def turn_off(self) -> None:
        """Stop the server (also when it stops itself) and close its window."""
        if not self.running:
            return
        self.running = False
        await self._stop()
        if self.gui is not None:
            self.announce(f"close\n{self.gui[1]}\n")


class Menu:
    """The Controller: the control stack and the commands of port 10020 (Controller::takeLine)."""

    def __init__(
        self,
        root: Control,
        send: Callable[[str], None],
        configure: Callable[[str, str], None],
        *,
        console: Callable[[str], None] = lambda text: None,
        gui_connected: Callable[[], bool] = lambda: True,
    ) -> None:
        self.root = root
        self.send = send
        self.configure = configure
        self.console = console
        self.gui_connected = gui_connected
        self.stack: list[Control] = []
        self.hellos = 0  # a static counter on the robot: it grows for the whole boot
        self.stack.append(root)  # the root is entered at boot, before any GUI connects
        root.hilight_first()

    async def take_line(self, line: str) -> None:
        """One line from the GUI (``;`` separates commands; malformed lines are logged, never answered)."""
        try:
            args = shlex.split(line, posix=True)
        except ValueError:
            _log.info("controller_malformed", line=line)
            raise
        group: list[str] = []
        for a in [*args, ";"]:
            if a != ";":
                group.append(";" if a == "\\;" else a)
            elif group:
                await self._command(group)
                group = []

    async def _command(self, args: list[str]) -> None:
        await self._check()
        cmd, rest = args[0], args[1:]
        top = self.stack[-1]
        if not cmd.startswith("!"):
            await self.set_next(await top.take_input(args, self))
        elif cmd == "!refresh":
            self.show(top)
        elif cmd == "!reset":
            await self.reset()
        elif cmd == "!cancel":
            await self.set_next(None)  # ControlBase::doCancel
        elif cmd == "!select" and not rest:
            await self.set_next(await top.do_select(self))
        elif cmd == "!select":
            await self._select(self.root, rest[0])
            await self.refresh()
        elif cmd in ("!next", "!prev"):
            self.show(top.step(1 if cmd == "!next" else -1))
        elif cmd == "!dump_stack":
            self.dump_stack()
        elif cmd == "!hello":
            self.hellos += 1
            self.send(f"hello\n{self.hellos}\n")
        elif cmd == "!root":
            if rest:
                await self.set_next(await self.root.take_input(rest, self))
            self.dump_stack()  # Tekkotsu always sends it after !root
        elif cmd == "!hilight":
            top.hilights = sorted({int(a) for a in rest if a.isdigit() and int(a) < len(top.slots)})
            self.show(top)
        elif cmd == "!input":
            for i in list(top.hilights):
                slot = top.slots[i] if i < len(top.slots) else None
                if slot is not None:
                    await self.set_next(await slot.take_input(rest, self))
            await self.refresh()
        elif cmd == "!set" and rest and "=" in " ".join(rest):
            key, _, value = " ".join(rest).partition("=")
            self.configure(key.strip(), value.strip())
        # !msg, !post, !sim and unknown commands: nothing the simulator acts on, and no reply

    async def _select(self, item: Control, name: str) -> bool:
        """Depth first for a slot whose shown name (with its ``#``) equals ``name``; select it."""
        for i, slot in enumerate(item.slots):
            if slot is None:
                continue
            if slot.title() == name:
                ret = await item.take_input([str(i)], self)
                if ret is not None:
                    await self.set_next(ret)
                return True
            if await self._select(slot, name):
                return True
        return False

    def show(self, control: Control) -> None:
        """Send ``control``'s refresh block to the GUI, or print the menu on the console when none is connected."""
        if self.gui_connected():
            self.send(control.block())
        else:
            self.console(control.console_text())

    async def refresh(self) -> None:
        """Show the control on top of the stack."""
        await self._check()
        self.show(self.stack[-1])

    def dump_stack(self) -> None:
        """``stack_dump``: the depth, then each control's name from the bottom."""
        self.send(f"stack_dump\n{len(self.stack)}\n" + "".join(c.title() + "\n" for c in self.stack))

    async def reset(self) -> None:
        """Back to the root menu."""
        while len(self.stack) > 1:
            await self.pop()
        if self.stack:
            self.stack.pop().deactivate()
        await self.refresh()

    async def set_next(self, nxt: Control | None) -> None:
        """Controller::setNext: None pops, a new control is pushed."""
        if nxt is None:
            await self.pop()
        elif not self.stack or nxt is not self.stack[-1]:
            await self.push(nxt)

    async def push(self, control: Control) -> None:
        self.stack.append(control)
        self.send("push\n")
        await self.set_next(await control.activate(self))

    async def pop(self) -> None:
        if self.stack:
            self.stack.pop().deactivate()
        self.send("pop\n")
        await self.refresh()

    async def _check(self) -> None:
        if not self.stack:
            self.stack.append(self.root)
            nxt = await self.root.activate(self)
            if nxt is not None and nxt is not self.root:
                await self.push(nxt)
