"""GestureService over gRPC: translates messages to ModelManager calls and errors to status codes.

Deliberately thin: no torch, no state beyond the manager. Every method goes through ``_guarded``,
which maps the core's errors to their status codes and turns anything unexpected into INTERNAL
with an error id that the server log repeats, so no client ever sees a bare UNKNOWN.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import grpc

from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc
from hagil_service.common.errors import InvalidInputError, ResourceExhaustedError
from hagil_service.server import convert
from hagil_service.server.calls import _guarded, call_deadline, caller_key, end_call
from hagil_service.serving.limits.admission import StreamAdmission
from hagil_service.serving.limits.answer_budget import AnswerBudget
from hagil_service.serving.limits.response_size import check_predict_response, predict_response_bytes

if TYPE_CHECKING:
    from hagil_service.server.manager import ModelManager
    from hagil_service.serving.streams import PredictStream


SERVICE_NAME = pb.DESCRIPTOR.services_by_name["GestureService"].full_name


class GestureServicer(pb_grpc.GestureServiceServicer):
    def __init__(self, manager: ModelManager) -> None:
        self.manager = manager
        self.admission = StreamAdmission(manager.settings)
        self.answers = AnswerBudget(manager.settings.limits.max_answer_bytes_in_flight)

    def _check_response(self, model_id: str, version: int, top_k: int, hands: int, images: bool) -> int:
        """RESOURCE_EXHAUSTED unless the answer fits the send limit; its estimated size."""
        loaded = self.manager.serving(model_id, version)
        top_k = top_k or self.manager.settings.prediction.top_k
        limit = self.manager.settings.limits.max_message_bytes
        label = loaded.label_bytes
        check_predict_response(hands, top_k, loaded.class_names, limit, from_images=images, label_bytes=label)
        return predict_response_bytes(hands, top_k, loaded.class_names, images, label)

    def _hands_per_image(self, model_id: str) -> int:
        most = self.manager.backend_settings(model_id).params.get("num_hands", 2)
        return most if isinstance(most, int) and most > 0 else 2  # hands one image may hold

    @_guarded
    def Predict(self, request: pb.PredictRequest, context: grpc.ServicerContext) -> pb.PredictResponse:
        model_id = convert.model_id_of(request.model_id)
        size = 0
        if request.landmarks.values:  # bound the answer before the rows are even converted
            rows = len(request.landmarks.values) // (21 * (request.landmarks.dims or 3))
            size = self._check_response(model_id, request.version, request.top_k, max(1, rows), False)
        elif request.images:
            hands = len(request.images) * self._hands_per_image(model_id)
            size = self._check_response(model_id, request.version, request.top_k, hands, True)
        with self.answers.hold(size):  # the server-wide bound on answers being built at once
            return self._predict(model_id, request, context)

    def _predict(
        self, model_id: str, request: pb.PredictRequest, context: grpc.ServicerContext
    ) -> pb.PredictResponse:
        landmarks = convert.landmarks_from_proto(request.landmarks)
        if request.images and landmarks is not None:
            raise InvalidInputError("send images or landmarks in one PredictRequest, not both")
        thr = convert.unknown_threshold_of(request)
        if landmarks is not None:
            result = self.manager.predict_landmarks(
                model_id, landmarks, request.version, request.top_k, unknown_threshold=thr
            )
        elif request.images:
            images = convert.images_from_proto(request.images)
            result = self.manager.predict_images(
                model_id,
                images,
                request.version,
                request.top_k,
                unknown_threshold=thr,
                strict=request.strict,
                deadline=call_deadline(context),
            )
        else:
            raise InvalidInputError("PredictRequest has neither images nor landmarks")
        return convert.predict_to_proto(result)

    def _frame_answer_bytes(self, stream: PredictStream, frame: pb.VideoFrame) -> int:
        """A frame's bounds before any work: hands per frame, and its answer against the send limit
        (as Predict's); RESOURCE_EXHAUSTED past either. Its estimated answer size."""
        values = len(frame.landmarks.values)
        images = not values and bool(frame.image)
        hands = (
            self._hands_per_image(stream.model_id) if images else values // (21 * (frame.landmarks.dims or 3))
        )
        cap = self.manager.settings.limits.max_hands_per_frame
        if hands > cap:
            raise ResourceExhaustedError(
                f"frame {stream.frame_index} holds {hands} hands; a stream frame may hold at most {cap} "
                "(limits.max_hands_per_frame): send more hands in a Predict request, or fewer per frame"
            )
        try:
            return self._check_response(stream.model_id, stream.version, stream.top_k, max(1, hands), images)
        except ResourceExhaustedError as exc:
            raise ResourceExhaustedError(f"frame {stream.frame_index}: {exc}") from None

    @_guarded
    def StreamPredict(
        self, request_iterator: Iterator[pb.StreamPredictRequest], context: grpc.ServicerContext
    ) -> Iterator[pb.StreamPredictResponse]:
        with self.admission.admit(caller_key(context)):  # RESOURCE_EXHAUSTED past a stream cap
            requests = self.admission.watch(request_iterator, lambda message: end_call(context, message))
            yield from self._stream(requests, context)

    def _stream(
        self, request_iterator: Iterator[pb.StreamPredictRequest], context: grpc.ServicerContext
    ) -> Iterator[pb.StreamPredictResponse]:
        stream = None
        try:
            for index, req in enumerate(request_iterator):
                kind = req.WhichOneof("kind")
                if kind == "config":
                    if stream is not None:
                        raise InvalidInputError(
                            f"message {index}: StreamConfig must come first, and only once"
                        )
                    cfg = req.config
                    stream = self.manager.open_stream(
                        convert.model_id_of(cfg.model_id),
                        cfg.version,
                        cfg.smoothing_window,
                        cfg.top_k,
                        cfg.skip_bad_frames,
                        unknown_threshold=convert.unknown_threshold_of(cfg),
                        hold_frames=cfg.hold_frames,
                    )
                    continue
                if kind != "frame":
                    raise InvalidInputError(f"message {index} has neither a config nor a frame")
                if stream is None:
                    stream = self.manager.open_stream("default")
                frame = req.frame
                with self.answers.hold(self._frame_answer_bytes(stream, frame)):
                    try:
                        landmarks = convert.landmarks_from_proto(
                            frame.landmarks, f"frame {stream.frame_index}"
                        )
                        result = stream.process(frame.image or None, landmarks, frame.timestamp_ms)
                    except InvalidInputError as exc:
                        result = stream.bad_frame(exc)
                    answer = convert.frame_to_proto(result)
                yield answer
        finally:
            if stream is not None:
                stream.close()

    @_guarded
    def AddClass(
        self, request: pb.AddClassRequest, context: grpc.ServicerContext
    ) -> Iterator[pb.AddClassProgress]:
        job = self.manager.submit_add_class(convert.add_class_spec(request), call_deadline(context))
        context.add_callback(job.cancel)  # the caller left: drop the job if it has not started
        for event in job.events():
            yield convert.event_to_proto(event)

    @_guarded
    def Evaluate(self, request: pb.EvaluateRequest, context: grpc.ServicerContext) -> pb.EvaluateResponse:
        samples = [convert.samples_from_proto(s.label, s.images, s.landmarks) for s in request.samples]
        result = self.manager.evaluate(
            convert.model_id_of(request.model_id), samples, request.version, call_deadline(context)
        )
        return convert.evaluation_to_proto(result)

    @_guarded
    def ListModels(
        self, request: pb.ListModelsRequest, context: grpc.ServicerContext
    ) -> pb.ListModelsResponse:
        return pb.ListModelsResponse(models=[convert.model_to_proto(m) for m in self.manager.list_models()])

    @_guarded
    def ListVersions(
        self, request: pb.ListVersionsRequest, context: grpc.ServicerContext
    ) -> pb.ListVersionsResponse:
        model_id = convert.model_id_of(request.model_id)
        current = self.manager.current_version(model_id)
        versions = self.manager.list_versions(model_id)
        return pb.ListVersionsResponse(versions=[convert.version_to_proto(v, current) for v in versions])

    @_guarded
    def GetVersion(self, request: pb.GetVersionRequest, context: grpc.ServicerContext) -> pb.VersionInfo:
        model_id = convert.model_id_of(request.model_id)
        record = self.manager.get_version(model_id, request.version)
        return convert.version_to_proto(record, self.manager.current_version(model_id))

    @_guarded
    def Rollback(self, request: pb.RollbackRequest, context: grpc.ServicerContext) -> pb.VersionInfo:
        if not request.version:
            raise InvalidInputError("RollbackRequest.version must name the version to make current")
        record = self.manager.rollback(convert.model_id_of(request.model_id), request.version, request.note)
        return convert.version_to_proto(record, record.version)

    @_guarded
    def ListClasses(
        self, request: pb.ListClassesRequest, context: grpc.ServicerContext
    ) -> pb.ListClassesResponse:
        model_id = convert.model_id_of(request.model_id)
        version, classes = self.manager.list_classes(model_id, request.version)
        return convert.classes_to_proto(model_id, version, classes)

    # ----- class lifecycle -------------------------------------------------------------------------
    @_guarded
    def UpdateClass(
        self, request: pb.UpdateClassRequest, context: grpc.ServicerContext
    ) -> Iterator[pb.AddClassProgress]:
        job = self.manager.submit_lifecycle(convert.lifecycle_spec(request), call_deadline(context))
        context.add_callback(job.cancel)
        for event in job.events():
            yield convert.event_to_proto(event)

    def _edit(self, request: Any, context: grpc.ServicerContext) -> Any:
        """Queue the edit on its model and wait for it (bounded by the call's deadline)."""
        job = self.manager.submit_lifecycle(convert.lifecycle_spec(request), call_deadline(context))
        context.add_callback(job.cancel)
        return job, job.wait(context.time_remaining())

    @_guarded
    def RemoveClass(self, request: pb.RemoveClassRequest, context: grpc.ServicerContext) -> pb.VersionInfo:
        _, record = self._edit(request, context)
        return convert.version_to_proto(record, record.version)

    @_guarded
    def RenameClass(self, request: pb.RenameClassRequest, context: grpc.ServicerContext) -> pb.VersionInfo:
        _, record = self._edit(request, context)
        return convert.version_to_proto(record, record.version)

    @_guarded
    def MergeClasses(self, request: pb.MergeClassesRequest, context: grpc.ServicerContext) -> pb.VersionInfo:
        _, record = self._edit(request, context)
        return convert.version_to_proto(record, record.version)

    @_guarded
    def EraseSubject(
        self, request: pb.EraseSubjectRequest, context: grpc.ServicerContext
    ) -> pb.EraseSubjectResponse:
        job, record = self._edit(request, context)
        return convert.erasure_to_proto(job.erasure, record)

    @_guarded
    def DeleteModel(
        self, request: pb.DeleteModelRequest, context: grpc.ServicerContext
    ) -> pb.DeleteModelResponse:
        report = self.manager.delete_model(request.model_id, request.confirm)  # no default model id
        return pb.DeleteModelResponse(
            model_id=report.model_id,
            deleted_versions=report.deleted_versions,
            deleted_files=report.deleted_blobs,
            deleted_jobs=report.deleted_jobs,
        )

    # ----- jobs ------------------------------------------------------------------------------------
    @_guarded
    def GetJob(self, request: pb.GetJobRequest, context: grpc.ServicerContext) -> pb.JobInfo:
        job = self.manager.get_job(convert.model_id_of(request.model_id), request.job_id)
        return convert.job_to_proto(job)

    @_guarded
    def ListJobs(self, request: pb.ListJobsRequest, context: grpc.ServicerContext) -> pb.ListJobsResponse:
        jobs = self.manager.list_jobs(convert.model_id_of(request.model_id), request.limit)
        return pb.ListJobsResponse(jobs=[convert.job_to_proto(j) for j in jobs])

    @_guarded
    def ExportVersion(
        self, request: pb.ExportVersionRequest, context: grpc.ServicerContext
    ) -> pb.ExportVersionResponse:
        from hagil_service.server.export import export_served_version  # onnx only when asked

        model_id = convert.model_id_of(request.model_id)
        out = export_served_version(self.manager, model_id, request.version, request.format, request.target)
        return pb.ExportVersionResponse(**asdict(out))  # its fields are the answer's, by name

    # ----- detection -------------------------------------------------------------------------------
    @_guarded
    def DetectHands(
        self, request: pb.DetectHandsRequest, context: grpc.ServicerContext
    ) -> pb.DetectHandsResponse:
        from hagil_service.serving.input.detection import detect_hands

        model_id = convert.model_id_of(request.model_id)
        images = convert.images_from_proto(request.images)
        found = detect_hands(self.manager.predictor, model_id, images, call_deadline(context))
        resp = pb.DetectHandsResponse(images_without_hand=found.images_without_hand, backend=found.backend)
        for hand in found.hands:
            convert.hand_to_proto(hand, resp.hands.add())
        for index, reason in found.images_unreadable:
            resp.images_unreadable.add(input_index=index, reason=reason)
        return resp

    @_guarded
    def ListExemplars(
        self, request: pb.ListExemplarsRequest, context: grpc.ServicerContext
    ) -> pb.ListExemplarsResponse:
        from hagil_service.serving.exemplar_view import class_exemplars

        loaded = self.manager.serving(convert.model_id_of(request.model_id), request.version)
        resp = pb.ListExemplarsResponse(model_id=loaded.model_id, model_version=loaded.version)
        for name, landmarks, total in class_exemplars(loaded, list(request.class_names), request.limit):
            entry = resp.classes.add(name=name, total=total)
            if len(landmarks):
                convert.landmarks_to_proto(landmarks, entry.landmarks)
        return resp
