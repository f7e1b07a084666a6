"""The review store: items (one per draft), reviews (every submitted verdict), reviewers,
sessions and an audit log, in SQLAlchemy 2.

SQLite under the data root (``DataRoot.review_db``, WAL mode) is the default; any
``postgresql://`` URL works as well (driver: psycopg 3). All writes that can race go through
a single conditional ``UPDATE ... WHERE version = :v`` so two reviewers can never both win.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import (
    Boolean,
    DateTime,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
    create_engine,
    event,
    func,
    select,
    update,
)
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, sessionmaker

from finevla_pipeline.review.dimensions import DIMENSION_KEYS, VerdictError, check_verdicts
from finevla_pipeline.review.textdiff import edit_distance, normalize_steps


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC).replace(tzinfo=None)  # stored naive, always UTC


class Base(DeclarativeBase):
    pass


class Reviewer(Base):
    __tablename__ = "reviewers"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    token_hash: Mapped[str | None] = mapped_column(String(64), unique=True, default=None)
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    is_bot: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class Item(Base):
    """One draft to verify. ``version`` increases on every accepted change."""

    __tablename__ = "items"
    __table_args__ = (UniqueConstraint("source", "episode_id", name="uq_item_episode"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    source: Mapped[str] = mapped_column(String(128), index=True)
    episode_id: Mapped[str] = mapped_column(String(256))
    episode_index: Mapped[int] = mapped_column(Integer)
    task: Mapped[str] = mapped_column(Text, default="")
    cluster: Mapped[str | None] = mapped_column(String(128), default=None)
    cluster_size: Mapped[int] = mapped_column(Integer, default=1)
    is_representative: Mapped[bool] = mapped_column(Boolean, default=True)
    dataset_dir: Mapped[str | None] = mapped_column(Text, default=None)
    cameras_json: Mapped[str] = mapped_column(Text, default="[]")
    draft_steps_json: Mapped[str] = mapped_column(Text)
    draft_slots_json: Mapped[str | None] = mapped_column(Text, default=None)
    draft_hash: Mapped[str] = mapped_column(String(64))
    annotator: Mapped[str | None] = mapped_column(String(128), default=None)
    model: Mapped[str | None] = mapped_column(String(256), default=None)
    prompt_version: Mapped[str | None] = mapped_column(String(64), default=None)
    status: Mapped[str] = mapped_column(String(16), default="pending", index=True)
    version: Mapped[int] = mapped_column(Integer, default=1)
    lease_owner: Mapped[str | None] = mapped_column(String(64), default=None)
    lease_expires: Mapped[dt.datetime | None] = mapped_column(DateTime, default=None)
    final_steps_json: Mapped[str | None] = mapped_column(Text, default=None)
    verdicts_json: Mapped[str | None] = mapped_column(Text, default=None)
    decision: Mapped[str | None] = mapped_column(String(16), default=None)
    note: Mapped[str | None] = mapped_column(Text, default=None)
    reviewer: Mapped[str | None] = mapped_column(String(64), default=None)
    # the deciding reviewer's own version (an automatic reviewer's, e.g. the sim oracle's,
    # so it can re-review its decisions when it changes); None for people
    reviewer_version: Mapped[str | None] = mapped_column(String(64), default=None)
    decided_at: Mapped[dt.datetime | None] = mapped_column(DateTime, default=None)
    edit_distance: Mapped[int | None] = mapped_column(Integer, default=None)
    imported_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)

    @property
    def draft_steps(self) -> dict[str, str]:
        return json.loads(self.draft_steps_json)

    @property
    def final_steps(self) -> dict[str, str] | None:
        return json.loads(self.final_steps_json) if self.final_steps_json else None

    @property
    def verdicts(self) -> dict[str, str]:
        return json.loads(self.verdicts_json) if self.verdicts_json else {}

    @property
    def cameras(self) -> list[str]:
        return list(json.loads(self.cameras_json or "[]"))


class Review(Base):
    """Every verdict ever submitted, accepted or refused (``outcome``)."""

    __tablename__ = "reviews"
    id: Mapped[int] = mapped_column(primary_key=True)
    item_id: Mapped[int] = mapped_column(ForeignKey("items.id"), index=True)
    source: Mapped[str] = mapped_column(String(128), index=True)
    reviewer: Mapped[str] = mapped_column(String(64))
    decision: Mapped[str] = mapped_column(String(16))
    steps_json: Mapped[str] = mapped_column(Text)
    verdicts_json: Mapped[str] = mapped_column(Text)
    note: Mapped[str] = mapped_column(Text, default="")
    base_version: Mapped[int] = mapped_column(Integer)
    outcome: Mapped[str] = mapped_column(String(16))  # accepted | conflict | lease_held
    reviewer_version: Mapped[str | None] = mapped_column(String(64), default=None)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class AuditLog(Base):
    __tablename__ = "audit_log"
    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    actor: Mapped[str] = mapped_column(String(64))
    action: Mapped[str] = mapped_column(String(32), index=True)
    source: Mapped[str | None] = mapped_column(String(128), default=None, index=True)
    item_id: Mapped[int | None] = mapped_column(Integer, default=None)
    detail_json: Mapped[str] = mapped_column(Text, default="{}")


class WebSession(Base):
    __tablename__ = "sessions"
    id_hash: Mapped[str] = mapped_column(String(64), primary_key=True)
    reviewer_id: Mapped[int] = mapped_column(ForeignKey("reviewers.id"))
    csrf_token: Mapped[str] = mapped_column(String(64))
    expires: Mapped[dt.datetime] = mapped_column(DateTime)


class Setting(Base):
    __tablename__ = "settings"
    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(Text)


# ---------------------------------------------------------------------------- engine
def sqlalchemy_url(url_or_path: str | Path) -> str:
    """``postgresql://`` -> psycopg 3 driver; a plain path -> ``sqlite:///path``."""
    s = str(url_or_path)
    if s.startswith(("postgresql://", "postgres://")):
        return "postgresql+psycopg://" + s.split("://", 1)[1]
    if "://" in s:
        return s
    Path(s).parent.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{Path(s).resolve()}"


def make_engine(url_or_path: str | Path) -> Engine:
    url = sqlalchemy_url(url_or_path)
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: Any, _rec: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()
    else:
        engine = create_engine(url, pool_pre_ping=True)
    return engine


class ReviewStore:
    """The store of one review database. Methods open their own short transactions."""

    def __init__(self, url_or_path: str | Path, lease_minutes: float = 20.0):
        self.engine = make_engine(url_or_path)
        self.lease = dt.timedelta(minutes=lease_minutes)
        Base.metadata.create_all(self.engine)
        _add_missing_columns(self.engine)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)

    @classmethod
    def from_config(cls, cfg: Any) -> ReviewStore:
        from finevla_pipeline.storage import DataRoot

        url = cfg.review.database_url or DataRoot(cfg.root).review_db
        return cls(url, lease_minutes=cfg.review.lease_minutes)

    def session(self) -> Session:
        return self._sessions()

    def dispose(self) -> None:
        self.engine.dispose()

    # -- settings / audit --------------------------------------------------------------
    def setting(self, key: str, default_factory: Any) -> str:
        """The stored value of ``key``; created once with ``default_factory()``."""
        with self.session() as s:
            row = s.get(Setting, key)
            if row is not None:
                return row.value
            s.add(Setting(key=key, value=str(default_factory())))
            try:
                s.commit()
            except IntegrityError:  # another process created it first: read theirs
                s.rollback()
            return s.get(Setting, key).value  # type: ignore[union-attr]

    @staticmethod
    def audit(s: Session, actor: str, action: str, *, source: str | None = None,
              item_id: int | None = None, **detail: Any) -> None:
        s.add(AuditLog(actor=actor, action=action, source=source, item_id=item_id,
                       detail_json=json.dumps(detail, sort_keys=True, default=str)))

    # -- queries -----------------------------------------------------------------------
    def item(self, item_id: int) -> Item | None:
        with self.session() as s:
            return s.get(Item, item_id)

    def queue(self, source: str | None = None, status: str | None = "pending",
              limit: int = 500) -> list[Item]:
        """Items ordered by cluster size (largest first), representatives first."""
        q = select(Item)
        if source:
            q = q.where(Item.source == source)
        if status:
            q = q.where(Item.status == status)
        q = q.order_by(Item.cluster_size.desc(), Item.is_representative.desc(),
                       Item.source, Item.episode_index).limit(limit)
        with self.session() as s:
            return list(s.scalars(q))

    def next_pending(self, reviewer: str, after_id: int | None = None) -> Item | None:
        now = utcnow()
        for it in self.queue(status="pending", limit=200):
            if it.id == after_id:
                continue
            if it.lease_owner in (None, reviewer) or (it.lease_expires and it.lease_expires < now):
                return it
        return None

    def progress(self, source: str | None = None) -> dict[str, int]:
        q = select(Item.status, func.count()).group_by(Item.status)
        if source:
            q = q.where(Item.source == source)
        with self.session() as s:
            counts = {k: int(v) for k, v in s.execute(q)}
        total = sum(counts.values())
        done = total - counts.get("pending", 0)
        return {"total": total, "done": done, "pending": counts.get("pending", 0),
                "approved": counts.get("approved", 0), "rejected": counts.get("rejected", 0)}

    def sources(self) -> list[str]:
        with self.session() as s:
            return sorted(s.scalars(select(Item.source).distinct()))

    def dashboard(self) -> dict[str, Any]:
        with self.session() as s:
            by_source = s.execute(select(Item.source, Item.status, func.count())
                                  .group_by(Item.source, Item.status)).all()
            by_reviewer = s.execute(
                select(Review.reviewer, Review.source, Review.decision, Review.outcome,
                       func.count()).group_by(Review.reviewer, Review.source, Review.decision,
                                              Review.outcome)).all()
        sources: dict[str, dict[str, int]] = {}
        for src, status, n in by_source:
            sources.setdefault(src, {"pending": 0, "approved": 0, "rejected": 0})[status] = int(n)
        reviewers: dict[str, dict[str, int]] = {}
        for name, _src, decision, outcome, n in by_reviewer:
            row = reviewers.setdefault(name, {"approved": 0, "corrected": 0, "rejected": 0,
                                              "refused": 0})
            key = decision if outcome == "accepted" else "refused"
            row[key] = row.get(key, 0) + int(n)
        return {"sources": sources, "reviewers": reviewers}

    def audit_entries(self, item_id: int | None = None, source: str | None = None
                      ) -> list[AuditLog]:
        q = select(AuditLog).order_by(AuditLog.id)
        if item_id is not None:
            q = q.where(AuditLog.item_id == item_id)
        if source is not None:
            q = q.where(AuditLog.source == source)
        with self.session() as s:
            return list(s.scalars(q))

    def reviews(self, item_id: int) -> list[Review]:
        with self.session() as s:
            return list(s.scalars(select(Review).where(Review.item_id == item_id)
                                  .order_by(Review.id)))

    def decided(self, source: str, status: str = "approved") -> list[Item]:
        with self.session() as s:
            return list(s.scalars(select(Item).where(Item.source == source,
                                                     Item.status == status)
                                  .order_by(Item.episode_index)))

    def verdict_marks(self) -> dict[str, int]:
        """Per source, the id of the newest verdict audit entry (the sensor's cursor)."""
        q = (select(AuditLog.source, func.max(AuditLog.id))
             .where(AuditLog.action == "decision", AuditLog.source.is_not(None))
             .group_by(AuditLog.source))
        with self.session() as s:
            return {str(src): int(mx) for src, mx in s.execute(q)}

    # -- leases ------------------------------------------------------------------------
    def acquire_lease(self, item_id: int, reviewer: str) -> LeaseResult:
        """Lease the item to ``reviewer`` unless another holds an unexpired lease."""
        now = utcnow()
        with self.session() as s:
            cond = (Item.lease_owner.is_(None) | (Item.lease_owner == reviewer)
                    | (Item.lease_expires < now))
            res = s.execute(update(Item).where(Item.id == item_id, Item.status == "pending", cond)
                            .values(lease_owner=reviewer, lease_expires=now + self.lease))
            it = s.get(Item, item_id)
            if it is None:
                return LeaseResult(False, None, "no such item")
            if res.rowcount == 1:
                self.audit(s, reviewer, "lease", source=it.source, item_id=item_id,
                           expires=it.lease_expires)
                s.commit()
                s.refresh(it)
                return LeaseResult(True, it, "")
            s.commit()
            if it.status != "pending":
                return LeaseResult(False, it, f"already {it.status} by {it.reviewer}")
            return LeaseResult(False, it, f"leased by {it.lease_owner} until "
                                          f"{it.lease_expires:%H:%M:%S} UTC")

    def release_lease(self, item_id: int, reviewer: str) -> None:
        with self.session() as s:
            res = s.execute(update(Item).where(Item.id == item_id, Item.lease_owner == reviewer)
                            .values(lease_owner=None, lease_expires=None))
            if res.rowcount:
                it = s.get(Item, item_id)
                self.audit(s, reviewer, "release", source=it.source if it else None,
                           item_id=item_id)
            s.commit()

    # -- verdicts ----------------------------------------------------------------------
    def decide(self, item_id: int, reviewer: str, action: str, *, base_version: int,
               steps: dict[str, str] | list[str] | None, verdicts: dict[str, str],
               note: str = "", reviewer_version: str | None = None) -> DecisionResult:
        """Record a verdict. ``action``: approve | correct | reject. ``reviewer_version``:
        an automatic reviewer's own version, recorded on the decision.

        Refused (and still recorded as a review + audit entry, nothing lost) when the item's
        version moved on since ``base_version`` or another reviewer holds the lease; refused
        with VerdictError and nothing recorded when the note or steps exceed the caps of
        :func:`check_sizes`.
        """
        check_sizes(steps, note, verdicts)  # before anything is read or stored
        it = self.item(item_id)
        if it is None:
            raise LookupError(f"no review item {item_id}")
        decision, final, verdicts = _validate(it, action, steps, verdicts, note)
        stale = it.version != base_version or it.status != "pending"
        # a stale submission is refused below: no edit distance for it
        dist = edit_distance(it.draft_steps, final) if final is not None and not stale else None
        now = utcnow()
        with self.session() as s:
            lease_ok = (Item.lease_owner.is_(None) | (Item.lease_owner == reviewer)
                        | (Item.lease_expires < now))
            res = s.execute(
                update(Item)
                .where(Item.id == item_id, Item.version == base_version,
                       Item.status == "pending", lease_ok)
                .values(status="rejected" if decision == "rejected" else "approved",
                        version=Item.version + 1, decision=decision,
                        final_steps_json=None if final is None else json.dumps(final),
                        verdicts_json=json.dumps(verdicts), note=note or None,
                        reviewer=reviewer, decided_at=now, edit_distance=dist,
                        reviewer_version=reviewer_version,
                        lease_owner=None, lease_expires=None))
            won = res.rowcount == 1
            cur = s.get(Item, item_id)
            assert cur is not None
            s.refresh(cur)
            if won:
                outcome, why = "accepted", ""
            elif cur.version != base_version or cur.status != "pending":
                outcome = "conflict"
                why = (f"item {item_id} changed since you opened it (your version {base_version},"
                       f" now {cur.version}: {cur.decision or cur.status} by {cur.reviewer})")
            else:
                outcome = "lease_held"
                why = f"item {item_id} is leased by {cur.lease_owner}"
            s.add(Review(item_id=item_id, source=it.source, reviewer=reviewer, decision=decision,
                         steps_json=json.dumps(final if final is not None else it.draft_steps),
                         verdicts_json=json.dumps(verdicts), note=note,
                         base_version=base_version, outcome=outcome,
                         reviewer_version=reviewer_version))
            self.audit(s, reviewer, "decision" if won else "decision_refused", source=it.source,
                       item_id=item_id, decision=decision, outcome=outcome,
                       base_version=base_version, verdicts=verdicts, edit_distance=dist,
                       note=note, steps=final)
            s.commit()
            return DecisionResult(won, outcome, why, cur)

    def reopen(self, item_id: int, reviewer: str, *, base_version: int, reason: str) -> bool:
        """Put ``reviewer``'s own decision on the item back to pending (a new version), for
        ``reviewer`` to decide again. One conditional UPDATE: an item decided by anyone
        else, or changed since ``base_version``, is left alone (False). The decision stays
        in ``reviews`` and the audit log."""
        with self.session() as s:
            res = s.execute(
                update(Item)
                .where(Item.id == item_id, Item.version == base_version,
                       Item.status != "pending", Item.reviewer == reviewer)
                .values(status="pending", version=Item.version + 1, decision=None,
                        final_steps_json=None, verdicts_json=None, note=None, reviewer=None,
                        reviewer_version=None, decided_at=None, edit_distance=None,
                        lease_owner=None, lease_expires=None))
            if res.rowcount != 1:
                s.rollback()
                return False
            it = s.get(Item, item_id)
            self.audit(s, reviewer, "reopen", source=it.source if it else None,
                       item_id=item_id, base_version=base_version, reason=reason)
            s.commit()
            return True


def _add_missing_columns(engine: Engine) -> None:
    """Columns added to the models after a store was created (``create_all`` makes new
    tables only): added as nullable columns, so an existing store keeps working."""
    from sqlalchemy import inspect, text

    insp = inspect(engine)
    for table in (Item.__table__, Review.__table__):
        have = {c["name"] for c in insp.get_columns(table.name)}
        with engine.begin() as conn:
            for col in table.columns:
                if col.name not in have and col.nullable:
                    ddl = col.type.compile(dialect=engine.dialect)
                    conn.execute(text(f"ALTER TABLE {table.name} ADD COLUMN {col.name} {ddl}"))


@dataclass
class LeaseResult:
    ok: bool
    item: Item | None
    message: str


@dataclass
class DecisionResult:
    ok: bool
    outcome: str
    message: str
    item: Item


MAX_NOTE_CHARS = 4000
MAX_STEPS = 64
MAX_STEP_CHARS = 2000
MAX_VERDICTS = 32


def check_sizes(steps: dict[str, str] | list[str] | None, note: str,
                verdicts: dict[str, str]) -> None:
    """Refuse (VerdictError, nothing stored) notes, step lists and steps over the caps."""
    if len(note) > MAX_NOTE_CHARS:
        raise VerdictError(f"note: at most {MAX_NOTE_CHARS} characters, got {len(note)}")
    texts = list(steps.values()) if isinstance(steps, dict) else list(steps or [])
    if len(texts) > MAX_STEPS:
        raise VerdictError(f"steps: at most {MAX_STEPS}, got {len(texts)}")
    longest = max((len(str(t)) for t in texts), default=0)
    if longest > MAX_STEP_CHARS:
        raise VerdictError(f"steps: at most {MAX_STEP_CHARS} characters each, got {longest}")
    if len(verdicts) > MAX_VERDICTS:
        raise VerdictError(f"verdicts: at most {MAX_VERDICTS} entries, got {len(verdicts)}")


def _validate(it: Item, action: str, steps: dict[str, str] | list[str] | None,
              verdicts: dict[str, str], note: str
              ) -> tuple[str, dict[str, str] | None, dict[str, str]]:
    verdicts = check_verdicts(verdicts)
    draft = it.draft_steps
    final = normalize_steps(steps) if steps is not None else dict(draft)
    changed = list(final.values()) != list(draft.values())
    if action == "reject":
        if not note.strip():
            raise VerdictError("a rejection needs a note saying what is wrong")
        return "rejected", None, verdicts
    if action not in ("approve", "correct"):
        raise VerdictError(f"unknown action {action!r}; expected approve, correct or reject")
    if not final:
        raise VerdictError("an approved record needs at least one non-empty step")
    if action == "approve" and not changed:
        fails = [k for k in DIMENSION_KEYS if verdicts[k] == "fail"]
        if fails:
            raise VerdictError(f"approve as drafted, but {', '.join(fails)} marked fail: correct "
                               "the steps (correct & approve) or reject")
        return "approved", final, verdicts
    if action == "correct" and not changed:
        raise VerdictError("correct & approve, but the steps are unchanged from the draft")
    return "corrected", final, verdicts
